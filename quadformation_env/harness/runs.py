"""A run folder on disk: file names, atomic writes, JSON, model folders and their verification,
and the lock that gives a run folder one owner.

Model folders
=============

Every folder that holds a policy (a run's top level, its ``best/``, each
``checkpoints/step_<n>/``, ``final/`` of an RLlib run, a shipped checkpoint) has the same
files, none of which can run code when loaded:

========================  =======================================================================
``policy.pt``             the torch state dicts (the policy's weights; the optimisers' state, so
                          a checkpoint resumes), read with ``torch.load(weights_only=True)``
``normalizer.npz``        the observation and return statistics of ``VecNormalize`` as arrays,
                          read with ``numpy.load(allow_pickle=False)``
``config.json``           the run's :class:`~quadformation_env.harness.training.TrainConfig`: the
                          model, its spaces and its schedules are rebuilt from it
``manifest.json``         the format, the step count, the learner's scalars (a multiplier) and
                          every file's size and SHA-256; written last
========================  =======================================================================

:func:`verify_model_folder` checks every file listed in ``manifest.json`` against its size
and hash before anything is parsed, and the weights are loaded into the model that
``config.json`` describes (a weight of another shape is refused). A folder in the earlier
format (SB3's ``model.zip`` and a pickled ``vecnormalize.pkl``, both of which execute code
when unpickled) is refused with :class:`LegacyModelError`; :func:`load_model` flies it only
with ``trust_pickle=True``, and :func:`convert_legacy_folder` converts a trusted one once.

Every file is written into a temporary name in its folder and renamed into place
(``os.replace``), so a reader sees the old file or the new one, never part of one; a model
folder is built as ``.tmp_*`` and renamed whole.

:class:`RunLock` is an OS file lock on ``<run>/.lock``: one process writes a run folder at a
time, and the lock goes with the process, so a killed run leaves none behind.

stable-baselines3 and torch (the ``rl`` extra) are imported inside the functions that need them.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import socket
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CONFIG_FILE",
    "MANIFEST_FILE",
    "MODEL_FORMAT",
    "NORMALIZER_FILE",
    "POLICY_FILE",
    "STATE_FILE",
    "TEMPORARY_PREFIXES",
    "CheckpointError",
    "LegacyModelError",
    "ObsNormalizer",
    "RunInUseError",
    "RunLock",
    "atomic_write",
    "latest_checkpoint",
    "legacy_model",
    "read_run_config",
    "read_run_json",
    "remove_temporaries",
    "save_model_folder",
    "tree_records",
    "to_jsonable",
    "training_record",
    "verify_checkpoint",
    "verify_model_folder",
    "verify_tree",
    "write_json",
]

POLICY_FILE = "policy.pt"
"""Torch state dicts of a model folder (``torch.load(weights_only=True)``)."""
NORMALIZER_FILE = "normalizer.npz"
"""Normaliser statistics of a model folder (``numpy.load(allow_pickle=False)``)."""
CONFIG_FILE = "config.json"
"""File name of the training configuration (``TrainConfig`` as JSON)."""
MANIFEST_FILE = "manifest.json"
"""Format, step count and every file's size and SHA-256 of a model folder (written last)."""
STATE_FILE = "state.json"
"""A checkpoint's run bookkeeping (step count, best selection key, evaluations so far)."""
MODEL_FORMAT = "quadformation_env-model-2"
"""``manifest.json``'s ``format``."""
MODEL_FILES = (POLICY_FILE, NORMALIZER_FILE, CONFIG_FILE)
"""The files every model folder's manifest lists."""
LEGACY_FILES = ("model.zip", "vecnormalize.pkl")
"""The pickle-based files of the earlier format (SB3's zip, a pickled ``VecNormalize``)."""
LOCK_FILE = ".lock"
"""The run folder's lock file (:class:`RunLock`)."""
ALGO_STATE = ("num_timesteps", "_n_updates", "_episode_num", "lagrange_multiplier", "last_episode_cost")
"""Scalar attributes of an SB3 model kept in ``manifest.json`` (those the model has)."""
NORMALIZER_KEYS = ("obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count", "clip_obs",
                   "clip_reward", "gamma", "epsilon", "norm_obs", "norm_reward")
"""Arrays of ``normalizer.npz``: ``obs_*`` of shape ``(D,)`` (count a scalar), the rest scalars."""

RL_EXTRA_HINT = 'training needs stable-baselines3 and torch, the "rl" extra: pip install "quadformation_env[rl]"'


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
        raise CheckpointError(f"{path!r} is corrupt ({exc}); refusing to use it") from None
    if not isinstance(value, kind):
        want = "an object" if kind is dict else "a list"
        raise CheckpointError(f"{path!r} is corrupt (a JSON {type(value).__name__}, not {want}); refusing to use "
                              "it")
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


# ---------------------------------------------------------------------------------------------
# Model folders
# ---------------------------------------------------------------------------------------------
class LegacyModelError(CheckpointError):
    """A model folder in the earlier pickle format (``model.zip``, ``vecnormalize.pkl``): loading
    it could run code, so it is refused unless the caller trusts it (``trust_pickle=True``)."""


def _file_record(path: str) -> dict[str, Any]:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())
    return {"size": os.path.getsize(path), "sha256": sha256(path)}


def normalizer_arrays(vn) -> dict[str, np.ndarray]:
    """The statistics and settings of a ``VecNormalize`` as the arrays of ``normalizer.npz``."""
    obs = vn.obs_rms
    return {"obs_mean": np.asarray(obs.mean, np.float64), "obs_var": np.asarray(obs.var, np.float64),
            "obs_count": np.float64(obs.count), "ret_mean": np.float64(vn.ret_rms.mean),
            "ret_var": np.float64(vn.ret_rms.var), "ret_count": np.float64(vn.ret_rms.count),
            "clip_obs": np.float64(vn.clip_obs), "clip_reward": np.float64(vn.clip_reward),
            "gamma": np.float64(vn.gamma), "epsilon": np.float64(vn.epsilon),
            "norm_obs": np.bool_(vn.norm_obs), "norm_reward": np.bool_(vn.norm_reward)}


def make_vecnormalize(venv, arrays: dict[str, np.ndarray]):
    """A ``VecNormalize`` over ``venv`` with the statistics and settings of ``arrays``
    (:func:`normalizer_arrays`); its discounted returns start at zero, as after SB3's own load."""
    from stable_baselines3.common.vec_env import VecNormalize

    vn = VecNormalize(venv, norm_obs=bool(arrays["norm_obs"]), norm_reward=bool(arrays["norm_reward"]),
                      clip_obs=float(arrays["clip_obs"]), clip_reward=float(arrays["clip_reward"]),
                      gamma=float(arrays["gamma"]), epsilon=float(arrays["epsilon"]))
    if vn.obs_rms.mean.shape != arrays["obs_mean"].shape:
        raise CheckpointError(f"{NORMALIZER_FILE} holds statistics of {arrays['obs_mean'].shape[0]} observation "
                              f"columns, the env has {vn.obs_rms.mean.shape[0]}; refusing to use it")
    vn.obs_rms.mean, vn.obs_rms.var = arrays["obs_mean"].copy(), arrays["obs_var"].copy()
    vn.obs_rms.count = float(arrays["obs_count"])
    vn.ret_rms.mean, vn.ret_rms.var = float(arrays["ret_mean"]), float(arrays["ret_var"])
    vn.ret_rms.count = float(arrays["ret_count"])
    return vn


def _torch_state(model) -> dict[str, Any]:
    """The model's state dicts by SB3's own names (``policy``, ``policy.optimizer``, ...)."""
    names, _ = model._get_torch_save_params()
    out = {}
    for name in names:
        obj = model
        for part in name.split("."):
            obj = getattr(obj, part)
        out[name] = obj.state_dict()
    return out


def save_model_folder(model, normalizer: dict[str, np.ndarray] | Any, config: dict, folder: str,
                      extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write a model folder (module docstring) into the existing ``folder``; return its manifest.

    Args:
        model: The SB3 model (``PPO`` or a subclass).
        normalizer: A ``VecNormalize`` or the arrays of :func:`normalizer_arrays`.
        config: The run's configuration as a dict (``TrainConfig.to_dict()``).
        extra: More JSON files of the folder (``{"selection.json": {...}}``), listed and hashed
            in the manifest like the others.
    """
    import torch

    arrays = normalizer if isinstance(normalizer, dict) else normalizer_arrays(normalizer)
    atomic_write(os.path.join(folder, POLICY_FILE), lambda fh: torch.save(_torch_state(model), fh), binary=True)
    atomic_write(os.path.join(folder, NORMALIZER_FILE), lambda fh: np.savez(fh, **arrays), binary=True)
    write_json(config, os.path.join(folder, CONFIG_FILE))
    for name, doc in (extra or {}).items():
        write_json(doc, os.path.join(folder, name))
    names = [*MODEL_FILES, *(extra or {})]
    algo_state = {k: to_jsonable(getattr(model, k)) for k in ALGO_STATE if hasattr(model, k)}
    manifest = {"format": MODEL_FORMAT, "algo": config.get("algo"), "num_timesteps": int(model.num_timesteps),
                "algo_state": algo_state, "files": {n: _file_record(os.path.join(folder, n)) for n in names}}
    write_json(manifest, os.path.join(folder, MANIFEST_FILE))
    fsync_dir(folder)
    return manifest


def _legacy_files(folder: str) -> list[str]:
    return [n for n in LEGACY_FILES if os.path.isfile(os.path.join(folder, n))]


def legacy_model(folder: str | os.PathLike) -> bool:
    """``folder`` holds a model of the earlier pickle format only (no ``manifest.json``)."""
    folder = os.fspath(folder)
    return not os.path.isfile(os.path.join(folder, MANIFEST_FILE)) and bool(_legacy_files(folder))


def verify_model_folder(path: str | os.PathLike) -> dict[str, Any]:
    """The ``manifest.json`` of a model folder after checking every file it lists (size and
    SHA-256) before anything else is read from the folder.

    Raises:
        LegacyModelError: The folder holds only the earlier pickle format.
        CheckpointError: No manifest, a garbled one, a missing, truncated or altered file.
    """
    path = os.fspath(path)
    mpath = os.path.join(path, MANIFEST_FILE)
    if not os.path.isfile(mpath):
        if legacy := _legacy_files(path):
            raise LegacyModelError(
                f"{path!r} holds a model in the earlier pickle format ({', '.join(legacy)}), which can run code "
                "when it is loaded; refusing to load it. If you trust where it came from, convert it once with "
                f"'python agents/convert_checkpoint.py --trust-pickle --paths {path}' (or evaluate it with "
                "--trust-pickle)")
        raise CheckpointError(f"{path!r} is not a model folder (no {MANIFEST_FILE}); a run's models are its top "
                              "level once it has finished, best/ and checkpoints/step_<n>/")
    try:
        with open(mpath, "rb") as fh:
            manifest = json.loads(fh.read().decode("utf-8"))
        if not isinstance(manifest, dict):
            raise TypeError(f"a JSON {type(manifest).__name__}, not an object")
        if manifest.get("format") != MODEL_FORMAT:
            raise ValueError(f"format {manifest.get('format')!r}, expected {MODEL_FORMAT!r}")
        files = manifest["files"]
        if not isinstance(files, dict):
            raise TypeError("'files' is not an object of file records")
        steps = manifest["num_timesteps"]
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"num_timesteps {steps!r}")
        if not isinstance(manifest.get("algo_state", {}), dict):
            raise TypeError("'algo_state' is not an object")
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{mpath!r} is corrupt ({exc}); refusing to load the model") from None
    for name in MODEL_FILES:
        if name not in files:
            raise CheckpointError(f"{mpath!r} is corrupt (it lists no {name}); refusing to load the model")
    for name, want in files.items():
        if not isinstance(name, str) or name != os.path.basename(name) or name in ("", ".", ".."):
            raise CheckpointError(f"{mpath!r} is corrupt (file name {name!r}); refusing to load the model")
        if not (isinstance(want, dict) and isinstance(want.get("size"), int) and isinstance(want.get("sha256"), str)):
            raise CheckpointError(f"{mpath!r} is corrupt (no size and sha256 for {name}); refusing to load the model")
        p = os.path.join(path, name)
        if not os.path.isfile(p):
            raise CheckpointError(f"{path!r} lacks {name}, which its {MANIFEST_FILE} lists; refusing to load it")
        size = os.path.getsize(p)
        if size != want["size"]:
            raise CheckpointError(f"{p!r} has {size} bytes, {MANIFEST_FILE} says {want['size']} (truncated or "
                                  "replaced); refusing to load the model")
        if sha256(p) != want["sha256"]:
            raise CheckpointError(f"{p!r} does not match its SHA-256 in {MANIFEST_FILE} (altered, or copied in from "
                                  "another model); refusing to load the model")
    return manifest


def _load_normalizer(path: str, name: str = NORMALIZER_FILE) -> dict[str, np.ndarray]:
    npath = os.path.join(path, name)
    try:
        with np.load(npath, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in NORMALIZER_KEYS}
        if arrays["obs_mean"].ndim != 1 or arrays["obs_var"].shape != arrays["obs_mean"].shape:
            raise ValueError(f"obs_mean {arrays['obs_mean'].shape} and obs_var {arrays['obs_var'].shape}")
        for k in NORMALIZER_KEYS:
            a = arrays[k]
            if a.dtype.kind not in "fb" or (k not in ("obs_mean", "obs_var") and a.shape != ()):
                raise ValueError(f"{k} has dtype {a.dtype} and shape {a.shape}")
            if a.dtype.kind == "f" and (np.any(np.isnan(a)) or (k not in ("clip_obs", "clip_reward")
                                                                 and not np.all(np.isfinite(a)))):
                raise ValueError(f"{k} is not finite")
        if np.any(arrays["obs_var"] < 0):
            raise ValueError("obs_var is negative")
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile) as exc:  # object arrays: ValueError
        raise CheckpointError(f"{npath!r} is corrupt ({exc}); refusing to load the model") from None
    return arrays


def _load_weights(path: str, device: str) -> dict[str, Any]:
    import torch

    ppath = os.path.join(path, POLICY_FILE)
    try:
        state = torch.load(ppath, map_location=device, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - whatever the restricted unpickler refuses
        raise CheckpointError(f"{ppath!r} is not a weights file that loads without running code "
                              f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                              "refusing to load the model") from None
    if not (isinstance(state, dict) and all(isinstance(v, dict) for v in state.values()) and "policy" in state):
        raise CheckpointError(f"{ppath!r} is corrupt (not the state dicts of a model); refusing to load the model")
    return state


def _apply_model_state(model, weights: dict[str, Any], manifest: dict[str, Any], path: str, with_optim: bool) -> None:
    names, _ = model._get_torch_save_params()
    for name in names:
        if name != "policy" and not with_optim:
            continue
        if name not in weights:
            raise CheckpointError(f"{os.path.join(path, POLICY_FILE)!r} lacks the state of {name}; refusing to load it")
        obj = model
        for part in name.split("."):
            obj = getattr(obj, part)
        try:
            obj.load_state_dict(weights[name])
        except (RuntimeError, ValueError, KeyError, TypeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CheckpointError(f"{os.path.join(path, POLICY_FILE)!r}: the weights of {name} do not fit the "
                                  f"model that {CONFIG_FILE} describes ({first}); refusing to load it") from None
    for key, value in manifest.get("algo_state", {}).items():
        if key not in ALGO_STATE:
            raise CheckpointError(f"{os.path.join(path, MANIFEST_FILE)!r} is corrupt (unknown algo_state {key!r})")
        if value is None:
            value = math.nan
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CheckpointError(f"{os.path.join(path, MANIFEST_FILE)!r} is corrupt (algo_state {key} = {value!r})")
        if hasattr(model, key):
            setattr(model, key, type(getattr(model, key))(value) if key != "last_episode_cost" else float(value))
    model.num_timesteps = int(manifest["num_timesteps"])


def verify_checkpoint(path: str) -> dict[str, Any]:
    """A checkpoint's ``state.json`` (with ``num_timesteps``) after :func:`verify_model_folder`.

    Raises:
        CheckpointError: As :func:`verify_model_folder`; no ``state.json`` in the manifest, or a
            step count that differs from the manifest's.
    """
    manifest = verify_model_folder(path)
    if STATE_FILE not in manifest["files"]:
        raise CheckpointError(f"checkpoint {path!r}: {MANIFEST_FILE} lists no {STATE_FILE}; refusing to load it")
    state = read_run_json(os.path.join(path, STATE_FILE), dict)
    if state.get("num_timesteps") != manifest["num_timesteps"]:
        raise CheckpointError(f"checkpoint {path!r}: {STATE_FILE} says {state.get('num_timesteps')!r} timesteps, "
                              f"{MANIFEST_FILE} {manifest['num_timesteps']}; refusing to load it")
    return {**state, "files": manifest["files"]}


def tree_records(folder: str) -> dict[str, dict[str, Any]]:
    """Size and SHA-256 of every file under ``folder``, by path relative to it (``/``-separated)."""
    out = {}
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            p = os.path.join(root, name)
            out[os.path.relpath(p, folder).replace(os.sep, "/")] = {"size": os.path.getsize(p), "sha256": sha256(p)}
    return out


def verify_tree(folder: str, records: Any, what: str) -> None:
    """Check that the files under ``folder`` are exactly ``records`` (:func:`tree_records`): none
    missing, none added, every size and SHA-256 the same.

    Raises:
        CheckpointError: Naming the first file that differs (``what`` names the folder's role).
    """
    if not isinstance(records, dict) or not records or not all(
            isinstance(r, dict) and isinstance(r.get("size"), int) and isinstance(r.get("sha256"), str)
            for r in records.values()):
        raise CheckpointError(f"{what} {folder!r}: no file records (size and sha256 of each file); refusing to load it")
    if not os.path.isdir(folder):
        raise CheckpointError(f"{what} {folder!r} is missing; refusing to load it")
    found = set()
    for root, _, files in os.walk(folder):
        for name in files:
            found.add(os.path.relpath(os.path.join(root, name), folder).replace(os.sep, "/"))
    if extra := sorted(found - set(records)):
        raise CheckpointError(f"{what} {folder!r} holds files it did not record ({', '.join(extra[:3])}); "
                              "refusing to load it")
    for rel, want in records.items():
        p = os.path.join(folder, *rel.split("/"))
        if rel not in found:
            raise CheckpointError(f"{what} {folder!r} lacks {rel}; refusing to load it")
        if os.path.getsize(p) != want["size"]:
            raise CheckpointError(f"{what} {folder!r}: {rel} has {os.path.getsize(p)} bytes, {want['size']} were "
                                  "recorded (truncated?); refusing to load it. Delete the folder to resume from "
                                  "the one before")
        if sha256(p) != want["sha256"]:
            raise CheckpointError(f"{what} {folder!r}: {rel} does not match its recorded SHA-256 (corrupt); refusing "
                                  "to load it. Delete the folder to resume from the one before")


# ---------------------------------------------------------------------------------------------
# Run folder ownership
# ---------------------------------------------------------------------------------------------
class RunInUseError(FileExistsError):
    """Another live process holds the run folder's lock."""


class RunLock:
    """One writer per run folder: an exclusive OS lock (``flock``) on ``<out_dir>/.lock``.

    The lock file records the holder (pid, host, start time, command line); a second
    :meth:`acquire` on the same folder, from this or another process, raises
    :class:`RunInUseError` naming it. The OS releases the lock when the holder exits, however
    it ends (SIGKILL included), so no stale lock is ever left. Use as a context manager.
    """

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.out_dir = os.fspath(out_dir)
        self.path = os.path.join(self.out_dir, LOCK_FILE)
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        os.makedirs(self.out_dir, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666 & ~umask())
        try:
            _lock(fd)
        except OSError:
            try:
                holder = os.read(fd, 4096).decode("utf-8", "replace").strip()
            finally:
                os.close(fd)
            try:
                h = json.loads(holder)
                who = (f"process {h.get('pid')} on {h.get('host')}, running since "
                       f"{time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(h.get('started', 0)))}: "
                       f"{h.get('command')}")
            except (ValueError, TypeError, AttributeError):
                who = "another process"
            raise RunInUseError(f"run folder {self.out_dir!r} is in use by {who}; wait for it to end or stop it, "
                                "or choose another --out") from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
                "command": " ".join(sys.argv) or sys.executable}
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, (json.dumps(info) + "\n").encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                _unlock(fd)
            finally:
                os.close(fd)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


try:
    import fcntl

    def _lock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)

    def _unlock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_UN)
except ImportError:  # pragma: no cover - Windows
    import msvcrt

    def _lock(fd: int) -> None:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)

    def _unlock(fd: int) -> None:
        os.lseek(fd, 0, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)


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
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ObsNormalizer | None:
        """From the arrays of ``normalizer.npz`` (``None`` if they do not normalise observations)."""
        if not bool(arrays["norm_obs"]):
            return None
        return cls(np.array(arrays["obs_mean"], dtype=np.float64), np.array(arrays["obs_var"], dtype=np.float64),
                   float(arrays["clip_obs"]), float(arrays["epsilon"]))

    @classmethod
    def load(cls, path: str | os.PathLike) -> ObsNormalizer | None:
        """From a ``normalizer.npz`` (read without unpickling; :class:`CheckpointError` if garbled)."""
        return cls.from_arrays(_load_normalizer(os.path.dirname(os.fspath(path)) or ".", os.path.basename(path)))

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
    docs = {name: read_run_json(path, dict) for name, path in paths.items() if path is not None}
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
            return read_run_json(path, dict)
    raise FileNotFoundError(f"no {CONFIG_FILE} in {model_dir!r} or its parent folders: not a training run folder")
