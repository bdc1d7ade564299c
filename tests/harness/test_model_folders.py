"""Model folders cannot run code, and every file is checked before use; run folders have one
owner and always restart (``quadformation_env.harness.runs``, ``training``, the scripts)."""

from __future__ import annotations

import base64
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quadformation_env.harness.models import load_model  # noqa: E402
from quadformation_env.harness.runs import (  # noqa: E402
    LEGACY_FILES,
    MANIFEST_FILE,
    CheckpointError,
    LegacyModelError,
    RunInUseError,
    RunLock,
    latest_checkpoint,
    sha256,
    tree_records,
    verify_model_folder,
    verify_tree,
)
from quadformation_env.harness.training import TrainConfig, train  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = {"scenario": "paper", "timesteps": 1500, "num_envs": 2, "n_steps": 256, "batch_size": 512, "n_epochs": 1,
        "eval_seeds": (1000,), "eval_every": 768, "checkpoint_every": 768, "verbose": 0, "progress_bar": False,
        "duration": 2.0, "action_mode": "residual", "residual_scale": 0.05}
QUICK_FLAGS = ["--scenario", "paper", "--num-envs", "2", "--n-steps", "256", "--batch-size", "512", "--n-epochs", "1",
               "--eval-seeds", "1000", "--eval-every", "768", "--checkpoint-every", "768", "--verbose", "0",
               "--duration", "2", "--residual-mode", "residual", "--residual-scale", "0.05"]


class _Payload:
    """Unpickling this writes ``marker``: the code a planted checkpoint would run."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def _script(name: str, *args: str, timeout: float = 300, check: bool = True, **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "agents", name), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, **kw)
    if check:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc


def _reseal(folder) -> None:
    """Recompute the manifest's hashes, as someone who planted a file would."""
    path = os.path.join(folder, MANIFEST_FILE)
    with open(path) as fh:
        manifest = json.load(fh)
    for name in manifest["files"]:
        p = os.path.join(folder, name)
        manifest["files"][name] = {"size": os.path.getsize(p), "sha256": sha256(p)}
    with open(path, "w") as fh:
        json.dump(manifest, fh)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("models") / "run")
    train(TrainConfig(out_dir=out, seed=0, **TINY))
    return out


@pytest.fixture(scope="module")
def other_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("models") / "other")
    train(TrainConfig(out_dir=out, seed=1, **TINY))
    return out


def _copy(src, tmp_path, name="m"):
    dst = str(tmp_path / name)
    shutil.copytree(src, dst)
    return dst


def test_a_model_folder_holds_no_pickle_and_loads_the_same_policy(run):
    for folder in (run, os.path.join(run, "best"), latest_checkpoint(run)):
        manifest = verify_model_folder(folder)
        assert {"policy.pt", "normalizer.npz", "config.json"} <= set(manifest["files"])
        assert not any(os.path.exists(os.path.join(folder, n)) for n in LEGACY_FILES)
        with np.load(os.path.join(folder, "normalizer.npz"), allow_pickle=False) as z:
            assert all(z[k].dtype != object for k in z.files)
    model, norm, cfg = load_model(run)
    obs = np.random.default_rng(0).normal(size=(5, model.observation_space.shape[0])).astype(np.float32)
    a1 = model.predict(norm(obs), deterministic=True)[0]
    model2, norm2, _ = load_model(run)
    np.testing.assert_array_equal(a1, model2.predict(norm2(obs), deterministic=True)[0])
    assert cfg["seed"] == 0 and model.num_timesteps == 1536


@pytest.mark.parametrize("target", ["policy.pt", "normalizer.npz"])
def test_a_planted_payload_never_runs_even_with_a_resealed_manifest(run, tmp_path, target):
    folder = _copy(run, tmp_path)
    marker = str(tmp_path / "ran.txt")
    if target == "policy.pt":
        import torch

        torch.save({"policy": {"w": _Payload(marker)}}, os.path.join(folder, target))
    else:
        with np.load(os.path.join(folder, target)) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["obs_mean"] = np.array([_Payload(marker)], dtype=object)
        np.savez(os.path.join(folder, target), **arrays)
    _reseal(folder)
    with pytest.raises(CheckpointError, match=target.replace(".", r"\.")):
        load_model(folder)
    proc = _script("evaluate.py", "--policies", "residual", "--model", folder, "--episodes", "1", "--duration", "1",
                   "--out", str(tmp_path / "ev"), "--no-figures", check=False)
    assert proc.returncode != 0 and target in proc.stderr, proc.stderr[-2000:]
    assert not os.path.exists(marker)


def _legacy_folder(run, tmp_path, marker):
    """A folder of the earlier format whose model.zip's data entry and vecnormalize.pkl carry payloads."""
    folder = str(tmp_path / "legacy")
    os.makedirs(folder)
    shutil.copy(os.path.join(run, "config.json"), folder)
    payload = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    with zipfile.ZipFile(os.path.join(folder, "model.zip"), "w") as zf:
        zf.writestr("data", json.dumps({"observation_space": {":type:": "<class 'x'>", ":serialized:": payload}}))
    with open(os.path.join(folder, "vecnormalize.pkl"), "wb") as fh:
        pickle.dump(_Payload(marker), fh)
    return folder


def test_a_folder_of_the_pickle_format_is_refused_and_never_unpickled(run, tmp_path):
    marker = str(tmp_path / "ran.txt")
    folder = _legacy_folder(run, tmp_path, marker)
    with pytest.raises(LegacyModelError, match="pickle format.*convert_checkpoint.py --trust-pickle --paths"):
        load_model(folder)
    for args in (["evaluate.py", "--policies", "residual", "--model", folder],
                 ["convert_checkpoint.py", "--paths", folder]):
        proc = _script(*args, "--out", str(tmp_path / "ev"), check=False) if args[0] == "evaluate.py" else _script(
            *args, check=False)
        assert proc.returncode != 0, proc.stdout[-1000:]
        assert "pickle" in proc.stderr, proc.stderr[-2000:]
    assert not os.path.exists(marker)
    with pytest.warns(UserWarning, match="trust_pickle"):
        try:
            load_model(folder, trust_pickle=True)  # what --trust-pickle admits: the payload runs
        except Exception:  # noqa: BLE001, S110 - the planted folder holds no model after the payload
            pass
    assert os.path.exists(marker)


def test_trust_pickle_converts_an_old_folder_to_the_same_policy(run, tmp_path):
    """An earlier-format folder (SB3's own save) flies the same actions before and after conversion."""
    from stable_baselines3 import PPO

    from quadformation_env.harness.models import convert_legacy_folder
    from quadformation_env.harness.runs import make_vecnormalize
    from quadformation_env.wrappers.sb3 import SB3VecEnv

    model, norm, cfg = load_model(run)
    folder = str(tmp_path / "old")
    os.makedirs(folder)
    shutil.copy(os.path.join(run, "config.json"), folder)
    model.save(os.path.join(folder, "model.zip"))
    with np.load(os.path.join(run, "normalizer.npz")) as z:
        vn = make_vecnormalize(SB3VecEnv(1, "paper", observe_time=False, action_mode="residual"),
                               {k: z[k] for k in z.files})
    vn.save(os.path.join(folder, "vecnormalize.pkl"))
    obs = np.random.default_rng(1).normal(size=(7, model.observation_space.shape[0])).astype(np.float32)
    with pytest.warns(UserWarning, match="pickle"):
        old, old_norm, _ = load_model(folder, trust_pickle=True)
    want = old.predict(old_norm(obs), deterministic=True)[0]
    refused = _script("evaluate.py", "--policies", "residual", "--model", folder, "--episodes", "1", "--duration", "1",
                      "--no-figures", "--out", str(tmp_path / "ev0"), check=False)
    assert refused.returncode == 2 and "pickle format" in refused.stderr, refused.stderr[-2000:]
    flown = _script("evaluate.py", "--policies", "residual", "--model", folder, "--episodes", "1", "--duration", "1",
                    "--no-figures", "--trust-pickle", "--out", str(tmp_path / "ev1"))
    assert "trust_pickle" in flown.stderr  # the warning says what it does
    with pytest.warns(UserWarning, match="pickle"):
        convert_legacy_folder(folder)
    assert not any(os.path.exists(os.path.join(folder, n)) for n in LEGACY_FILES)
    new, new_norm, _ = load_model(folder)
    np.testing.assert_array_equal(want, new.predict(new_norm(obs), deterministic=True)[0])
    assert isinstance(new, PPO)


@pytest.mark.parametrize("name", ["policy.pt", "normalizer.npz", "config.json"])
def test_a_file_swapped_in_from_another_model_is_refused_naming_it(run, other_run, tmp_path, name):
    folder = _copy(run, tmp_path)
    shutil.copy(os.path.join(other_run, name), os.path.join(folder, name))
    with pytest.raises(CheckpointError, match=f"{name}.*(SHA-256|bytes)"):
        load_model(folder)


@pytest.mark.parametrize("name", ["policy.pt", "normalizer.npz", "manifest.json"])
def test_a_truncated_file_is_refused_naming_it(run, tmp_path, name):
    folder = _copy(run, tmp_path)
    path = os.path.join(folder, name)
    with open(path, "r+b") as fh:
        fh.truncate(os.path.getsize(path) // 2)
    with pytest.raises(CheckpointError, match=name.replace(".", r"\.")):
        load_model(folder)
    _reseal(folder) if name != "manifest.json" else None
    with pytest.raises(CheckpointError, match=name.replace(".", r"\.")):  # resealed: refused when parsed
        load_model(folder)


@pytest.mark.parametrize("text", ['{"seed": 0', "[1, 2]", '{"algo": "nope"}', '{"net_arch": "x"}',
                                  '{"scenario": 3, "net_arch": [64, 64]}', '{"nosuchfield": 1}'])
def test_a_malformed_config_is_a_checkpoint_error(run, tmp_path, text):
    folder = _copy(run, tmp_path)
    with open(os.path.join(folder, "config.json"), "w") as fh:
        fh.write(text)
    _reseal(folder)
    with pytest.raises(CheckpointError, match="config.json"):
        load_model(folder)


def test_weights_of_another_shape_are_refused(run, tmp_path):
    folder = _copy(run, tmp_path)
    with open(os.path.join(folder, "config.json")) as fh:
        cfg = json.load(fh)
    cfg["net_arch"] = [32, 32]
    with open(os.path.join(folder, "config.json"), "w") as fh:
        json.dump(cfg, fh)
    _reseal(folder)
    with pytest.raises(CheckpointError, match="do not fit"):
        load_model(folder)


def test_resume_never_unpickles_a_resealed_checkpoint(run, tmp_path):
    folder = _copy(run, tmp_path, "run")
    marker = str(tmp_path / "ran.txt")
    import torch

    ckpt = latest_checkpoint(folder)
    torch.save({"policy": {"w": _Payload(marker)}}, os.path.join(ckpt, "policy.pt"))
    _reseal(ckpt)
    cfg = TrainConfig(out_dir=folder, seed=0, **{**TINY, "timesteps": 3000})
    with pytest.raises(CheckpointError, match="policy.pt"):
        train(cfg, resume=True)
    assert not os.path.exists(marker)


def test_rllib_checkpoint_trees_are_checked_file_by_file(tmp_path):
    tree = tmp_path / "algorithm"
    (tree / "learner").mkdir(parents=True)
    (tree / "learner" / "module_state.pkl").write_bytes(b"w" * 64)
    (tree / "metadata.json").write_text("{}")
    records = tree_records(str(tree))
    verify_tree(str(tree), records, "checkpoint")
    data = bytearray((tree / "learner" / "module_state.pkl").read_bytes())
    data[10] ^= 1
    (tree / "learner" / "module_state.pkl").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="module_state.pkl.*SHA-256"):
        verify_tree(str(tree), records, "checkpoint")
    (tree / "learner" / "module_state.pkl").write_bytes(b"w" * 10)
    with pytest.raises(CheckpointError, match="module_state.pkl has 10 bytes"):
        verify_tree(str(tree), records, "checkpoint")
    (tree / "learner" / "module_state.pkl").write_bytes(b"w" * 64)
    (tree / "planted.pkl").write_bytes(b"x")
    with pytest.raises(CheckpointError, match="did not record.*planted.pkl"):
        verify_tree(str(tree), records, "checkpoint")
    with pytest.raises(CheckpointError, match="no file records"):
        verify_tree(str(tree), None, "checkpoint")


def test_a_run_folder_has_one_writer(tmp_path):
    out = str(tmp_path / "run")
    with RunLock(out):
        with pytest.raises(RunInUseError, match=f"in use by process {os.getpid()}"):
            RunLock(out).acquire()
        with pytest.raises(RunInUseError, match="in use"):
            train(TrainConfig(out_dir=out, **TINY))
    assert not os.path.exists(os.path.join(out, "config.json"))  # the refused writer wrote nothing
    with RunLock(out):  # released: free again
        pass


def test_a_second_resume_into_a_live_run_is_refused_and_a_killed_run_leaves_no_lock(run, tmp_path):
    folder = _copy(run, tmp_path, "run")
    code = ("import sys, time; from quadformation_env.harness.runs import RunLock\n"
            f"lock = RunLock({folder!r}).acquire(); print('locked', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = {n: sha256(os.path.join(folder, n)) for n in ("config.json", "progress.csv")}
        proc = _script("train_residual_ppo.py", "--out", folder, "--resume", "--timesteps", "3000", check=False)
        assert proc.returncode != 0
        assert f"in use by process {holder.pid}" in proc.stderr, proc.stderr[-2000:]
        assert before == {n: sha256(os.path.join(folder, n)) for n in before}
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with RunLock(folder):  # the OS released the killed holder's lock
        pass


@pytest.mark.parametrize("bad", [["--scenario", "nope"], ["--agent-dt", "0.003"], ["--duration", "-1"]])
def test_a_start_refused_for_a_bad_value_leaves_the_command_usable(tmp_path, bad):
    out = str(tmp_path / "run")
    args = [*QUICK_FLAGS, "--timesteps", "700", "--out", out]
    proc = _script("train_residual_ppo.py", *args, *bad, check=False)
    assert proc.returncode != 0, proc.stdout[-1000:]
    assert not os.path.exists(os.path.join(out, "config.json"))
    _script("train_residual_ppo.py", *args)
    assert os.path.isfile(os.path.join(out, "manifest.json"))


@pytest.mark.parametrize("how", ["same command", "--resume"])
def test_a_run_killed_before_its_first_checkpoint_starts_afresh(tmp_path, how):
    """SIGKILL in the middle of the first rollout (after config.json, before any checkpoint)."""
    out = str(tmp_path / "run")
    args = [*QUICK_FLAGS, "--timesteps", "1e6", "--checkpoint-every", "1000000", "--eval-every", "0", "--out", out]
    proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "agents", "train_residual_ppo.py"), *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not os.path.isfile(os.path.join(out, "progress.csv")) and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert os.path.isfile(os.path.join(out, "config.json")) and latest_checkpoint(out) is None
    again = [*QUICK_FLAGS, "--timesteps", "700", "--out", out] if how == "same command" else [
        "--out", out, "--resume", "--timesteps", "700"]
    done = _script("train_residual_ppo.py", *again)
    assert "stopped before its first checkpoint; starting it afresh" in done.stderr
    assert latest_checkpoint(out) is not None and os.path.isfile(os.path.join(out, "manifest.json"))


def test_the_shipped_checkpoints_are_in_the_safe_format():
    root = os.path.join(ROOT, "agents", "checkpoints")
    for name in sorted(os.listdir(root)):
        folder = os.path.join(root, name)
        manifest = verify_model_folder(folder)
        assert set(os.listdir(folder)) == {MANIFEST_FILE, *manifest["files"]}, name
