"""A run folder on disk: its file names, atomic writes, JSON, checkpoints and their verification.

What a training run folder holds is listed in :mod:`quadformation_env.harness.training`. Every
file is written into a temporary name in its folder and renamed into place (``os.replace``),
so a reader sees the old file or the new one, never part of one; a checkpoint folder is
built as ``.tmp_*`` and renamed whole. :func:`verify_checkpoint` checks each checkpoint
file's size and SHA-256 against its ``state.json`` before anything is loaded from it.

stable-baselines3 and torch (the ``rl`` extra) are imported inside :func:`load_checkpoint` and
:func:`load_model` only.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CHECKPOINT_FORMAT",
    "CONFIG_FILE",
    "MODEL_FILE",
    "STATE_FILE",
    "TEMPORARY_PREFIXES",
    "VECNORM_FILE",
    "CheckpointError",
    "ObsNormalizer",
    "atomic_write",
    "latest_checkpoint",
    "load_checkpoint",
    "load_model",
    "read_run_config",
    "read_run_json",
    "training_record",
    "remove_temporaries",
    "to_jsonable",
    "verify_checkpoint",
    "write_json",
]

MODEL_FILE = "model.zip"
"""File name of the SB3 model inside a run / checkpoint folder."""
VECNORM_FILE = "vecnormalize.pkl"
"""File name of the pickled ``VecNormalize`` (observation and reward statistics)."""
CONFIG_FILE = "config.json"
"""File name of the training configuration (``TrainConfig`` as JSON)."""


RL_EXTRA_HINT = 'training needs stable-baselines3 and torch, the "rl" extra: pip install "quadformation_env[rl]"'
STATE_FILE = "state.json"
CHECKPOINT_FORMAT = 1
CHECKPOINT_FILES = (MODEL_FILE, VECNORM_FILE)

def require_sb3():
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:
        raise ImportError(RL_EXTRA_HINT) from exc


def json_float(x) -> float | None:
    """A JSON-friendly float (``None`` for NaN / inf / missing)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def to_jsonable(obj):
    """Recursively convert numpy scalars/arrays to Python types; NaN and inf become ``None``."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return json_float(obj)
    return obj


def atomic_write(path: str | os.PathLike, write, binary: bool = False) -> str:
    """Write a file atomically: ``write(fh)`` into a temporary file in the same folder, then
    ``os.replace`` it onto ``path`` (readers see the old file or the new one, never half of it).

    The temporary file gets the permissions of an ordinary file before the rename. The folder
    is created if missing. Returns the path written.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=os.path.splitext(path)[1], dir=folder)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})) as fh:
            write(fh)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json(obj, path: str | os.PathLike) -> str:
    """Write ``obj`` as JSON atomically (:func:`atomic_write`).

    Numpy types are converted and NaN / inf are written as ``null`` (strict JSON).
    """

    def dump(fh) -> None:
        json.dump(to_jsonable(obj), fh, indent=2, allow_nan=False)
        fh.write("\n")

    return atomic_write(path, dump)


class CheckpointError(RuntimeError):
    """A checkpoint or a run's file is missing, truncated or altered; nothing was loaded from it."""


def read_run_json(path: str, kind: type) -> Any:
    """The JSON ``kind`` (``dict`` or ``list``) in a run's file ``path``.

    Raises:
        CheckpointError: The file is not JSON (garbled, truncated) or not a ``kind``.
    """
    try:
        with open(path) as fh:
            value = json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path!r} is corrupt ({exc}); refusing to resume from it") from None
    if not isinstance(value, kind):
        want = "an object" if kind is dict else "a list"
        raise CheckpointError(f"{path!r} is corrupt (a JSON {type(value).__name__}, not {want}); refusing to resume "
                              "from it")
    return value


TEMPORARY_PREFIXES = (".tmp_", ".old_")
"""Names of the temporary files and folders a run writes before renaming them into place."""


def remove_temporaries(out_dir: str) -> list[str]:
    """Delete the temporary files and folders a killed run left in ``out_dir`` and its
    ``checkpoints/`` (names starting with :data:`TEMPORARY_PREFIXES`); returns their paths."""
    removed = []
    for folder in (out_dir, os.path.join(out_dir, "checkpoints")):
        if not os.path.isdir(folder):
            continue
        for name in sorted(os.listdir(folder)):
            if name.startswith(TEMPORARY_PREFIXES):
                path = os.path.join(folder, name)
                if os.path.isdir(path) and not os.path.islink(path):
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    os.remove(path)
                removed.append(path)
    return removed


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platform dependent
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def save_model_files(model, vn, folder: str) -> dict[str, dict[str, Any]]:
    """Write model.zip and vecnormalize.pkl into ``folder``; return their sizes and hashes."""
    model.save(os.path.join(folder, MODEL_FILE))
    vn.save(os.path.join(folder, VECNORM_FILE))
    files = {}
    for name in CHECKPOINT_FILES:
        p = os.path.join(folder, name)
        with open(p, "rb") as fh:
            os.fsync(fh.fileno())
        files[name] = {"size": os.path.getsize(p), "sha256": sha256(p)}
    return files


def umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def mkdtemp(prefix: str, folder: str) -> str:
    """``tempfile.mkdtemp`` with the permissions of an ordinary folder (mkdtemp makes it 0700)."""
    tmp = tempfile.mkdtemp(prefix=prefix, dir=folder)
    os.chmod(tmp, 0o777 & ~umask())
    return tmp


def replace_dir(tmp: str, final: str) -> None:
    """Move the complete folder ``tmp`` to ``final`` (an existing ``final`` is swapped out first)."""
    if os.path.exists(final):
        old = tempfile.mkdtemp(prefix=".old_", dir=os.path.dirname(final))
        os.replace(final, os.path.join(old, "x"))
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)
    fsync_dir(os.path.dirname(final))


def checkpoint_dirs(root: str) -> list[tuple[int, str]]:
    if not os.path.isdir(root):
        return []
    out = []
    for name in os.listdir(root):
        if name.startswith("step_") and name[5:].isdigit():
            out.append((int(name[5:]), os.path.join(root, name)))
    return sorted(out)


def latest_checkpoint(out_dir: str) -> str | None:
    """The newest ``checkpoints/step_<n>`` folder of a run (``None`` if there is none)."""
    dirs = checkpoint_dirs(os.path.join(out_dir, "checkpoints"))
    return dirs[-1][1] if dirs else None


def verify_checkpoint(path: str) -> dict[str, Any]:
    """``state.json`` of a checkpoint after checking every file's size and SHA-256.

    Raises:
        CheckpointError: missing or unreadable ``state.json``, a missing file, a size or hash
            mismatch, or a ``model.zip`` that is not a zip archive.
    """
    state_path = os.path.join(path, STATE_FILE)
    try:
        with open(state_path) as fh:
            state = json.load(fh)
        files = state["files"]
        steps = int(state["num_timesteps"])
        if not isinstance(files, dict):
            raise TypeError(f"'files' is a JSON {type(files).__name__}, not an object of file records")
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path!r} has no {STATE_FILE}: incomplete, refusing to load it") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path!r}: {STATE_FILE} is corrupt ({exc}); refusing to load it") from None
    for name in CHECKPOINT_FILES:
        p = os.path.join(path, name)
        want = files.get(name)
        if want is None or not os.path.isfile(p):
            raise CheckpointError(f"checkpoint {path!r} lacks {name}; refusing to load it")
        if not (isinstance(want, dict) and isinstance(want.get("size"), int) and isinstance(want.get("sha256"), str)):
            raise CheckpointError(f"checkpoint {path!r}: {STATE_FILE} is corrupt (no size and sha256 for {name}); "
                                  "refusing to load it")
        size = os.path.getsize(p)
        if size != want["size"]:
            raise CheckpointError(f"checkpoint {path!r}: {name} has {size} bytes, {STATE_FILE} says {want['size']} "
                                  "(truncated?); refusing to load it. Delete the folder to resume from the one before")
        if sha256(p) != want["sha256"]:
            raise CheckpointError(f"checkpoint {path!r}: {name} does not match its SHA-256 in {STATE_FILE} "
                                  "(corrupt); refusing to load it. Delete the folder to resume from the one before")
    if not zipfile.is_zipfile(os.path.join(path, MODEL_FILE)):
        raise CheckpointError(f"checkpoint {path!r}: {MODEL_FILE} is not a zip archive; refusing to load it")
    state["num_timesteps"] = steps
    return state


def load_checkpoint(path: str, venv, device: str = "cpu"):
    """``(model, vecnormalize, state)`` from a verified checkpoint, ``venv`` wrapped by the saved statistics."""
    from stable_baselines3.common.vec_env import VecNormalize

    from .marl import algo_class

    state = verify_checkpoint(path)
    vn = VecNormalize.load(os.path.join(path, VECNORM_FILE), venv)
    cls = algo_class((state.get("config") or {}).get("algo"))
    model = cls.load(os.path.join(path, MODEL_FILE), env=vn, device=device)
    if int(model.num_timesteps) != state["num_timesteps"]:
        raise CheckpointError(f"checkpoint {path!r}: the model has {model.num_timesteps} timesteps, {STATE_FILE} says "
                              f"{state['num_timesteps']}; refusing to use it")
    return model, vn, state


def load_model(model_dir: str | os.PathLike, device: str = "cpu"):
    """``(model, ObsNormalizer | None, config dict)`` of a run, ``best/`` or checkpoint folder (for evaluation).

    The model's class follows the run's ``algo`` (:func:`quadformation_env.harness.marl.algo_class`).

    A checkpoint folder (with ``state.json``) is verified first (:func:`verify_checkpoint`).
    """
    require_sb3()
    from .marl import algo_class

    model_dir = os.fspath(model_dir)
    if os.path.isfile(os.path.join(model_dir, STATE_FILE)):
        verify_checkpoint(model_dir)
    path = os.path.join(model_dir, MODEL_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no {MODEL_FILE} in {model_dir!r}")
    config = read_run_config(model_dir)
    model = algo_class(config.get("algo")).load(path, device=device)
    vpath = os.path.join(model_dir, VECNORM_FILE)
    normalizer = ObsNormalizer.load(vpath) if os.path.isfile(vpath) else None
    return model, normalizer, config


@dataclass(frozen=True)
class ObsNormalizer:
    """The observation half of a ``VecNormalize``: ``clip((obs - mean) / sqrt(var + eps), +-clip)``.

    The same formula, in the same precision, as ``VecNormalize.normalize_obs`` (float64, then
    float32), so a model sees exactly what it saw in training.
    """

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float
    epsilon: float

    @classmethod
    def from_vecnormalize(cls, vn) -> ObsNormalizer | None:
        """A copy of ``vn``'s observation statistics (``None`` if it does not normalise observations)."""
        if not getattr(vn, "norm_obs", False):
            return None
        return cls(np.array(vn.obs_rms.mean, dtype=np.float64), np.array(vn.obs_rms.var, dtype=np.float64),
                   float(vn.clip_obs), float(vn.epsilon))

    @classmethod
    def load(cls, path: str | os.PathLike) -> ObsNormalizer | None:
        """From a ``vecnormalize.pkl`` written by ``VecNormalize.save`` (needs stable-baselines3)."""
        with open(path, "rb") as fh:
            vn = pickle.load(fh)  # noqa: S301 - our own training output
        return cls.from_vecnormalize(vn)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs,
                       self.clip_obs).astype(np.float32)


def _find_up(model_dir: str, name: str) -> str | None:
    """``name`` in ``model_dir`` or one or two levels up (a run, its ``best/`` or a checkpoint)."""
    here = os.path.abspath(model_dir)
    for cand in (here, os.path.dirname(here), os.path.dirname(os.path.dirname(here))):
        path = os.path.join(cand, name)
        if os.path.isfile(path):
            return path
    return None


def training_record(model_dir: str | os.PathLike) -> dict[str, Any]:
    """What training a model took: ``{"algo", "scenario", "action_mode", "selected_at", "agent_steps",
    "wall_s"}`` from the folder's ``config.json``, ``selection.json`` (the step the selection
    picked this policy at) and its run's ``timing.json`` (agent-steps trained and the wall time of
    the whole run, evaluations included; ``None`` for a resumed run, whose timing covers its last
    part); ``None`` for what a folder does not record."""
    model_dir = os.fspath(model_dir)
    out: dict[str, Any] = {"algo": None, "scenario": None, "action_mode": None, "selected_at": None,
                           "agent_steps": None, "wall_s": None}
    paths = {name: _find_up(model_dir, name) for name in (CONFIG_FILE, "selection.json", "timing.json")}
    docs = {}
    for name, path in paths.items():
        if path is not None:
            with open(path) as fh:
                docs[name] = json.load(fh)
    cfg = docs.get(CONFIG_FILE, {})
    out.update({k: cfg.get(k) for k in ("algo", "scenario", "action_mode")})
    if cfg and out["algo"] is None:  # a config.json without "algo": shared-parameter PPO, TrainConfig's default
        out["algo"] = "ippo"
    out["selected_at"] = docs.get("selection.json", {}).get("timesteps")
    timing = docs.get("timing.json", {})
    out["agent_steps"] = timing.get("end_timesteps")
    if not timing.get("start_timesteps"):  # a resumed run's timing covers its last part only
        out["wall_s"] = timing.get("wall_s")
    return out


def read_run_config(model_dir: str | os.PathLike) -> dict[str, Any]:
    """The ``config.json`` of a run, best or checkpoint folder (searched there and one level up)."""
    model_dir = os.fspath(model_dir)
    for cand in (model_dir, os.path.dirname(os.path.abspath(model_dir)),
                 os.path.dirname(os.path.dirname(os.path.abspath(model_dir)))):
        path = os.path.join(cand, CONFIG_FILE)
        if os.path.isfile(path):
            with open(path) as fh:
                return json.load(fh)
    raise FileNotFoundError(f"no {CONFIG_FILE} in {model_dir!r} or its parent folders: not a training run folder")


