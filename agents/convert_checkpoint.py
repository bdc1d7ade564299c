"""Convert model folders of the earlier pickle format to the current one, in place.

    python agents/convert_checkpoint.py --trust-pickle runs/old_run

The earlier format kept a model as SB3's ``model.zip`` and its normaliser as a pickled
``vecnormalize.pkl``; unpickling either runs whatever code it holds, so the package no
longer loads them (:class:`quadformation_env.harness.runs.LegacyModelError`). This script
unpickles them once, for folders you made or trust (``--trust-pickle`` says so), and writes
``policy.pt`` (torch tensors), ``normalizer.npz`` (arrays), ``config.json`` and
``manifest.json`` (every file's size and SHA-256) in their place
(:func:`quadformation_env.harness.models.convert_legacy_folder`). The policy's actions do not change.

Each path may be a model folder or a run folder: every folder under it (two levels down)
that holds a ``model.zip`` is converted. ``--keep-pickle`` leaves the old files beside the
new ones.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from quadformation_env.harness.cli import parse_dataclass_args, run_main
from quadformation_env.harness.models import convert_legacy_folder
from quadformation_env.harness.runs import LEGACY_FILES


@dataclass(frozen=True)
class Args:
    """Convert model folders of the earlier pickle format (model.zip, vecnormalize.pkl) in place."""

    paths: tuple[str, ...] = ()
    """model or run folders to convert"""
    trust_pickle: bool = False
    """required: you trust these folders (converting unpickles them, which runs any code they hold)"""
    keep_pickle: bool = False
    """keep model.zip and vecnormalize.pkl beside the new files"""


def legacy_folders(path: str) -> list[str]:
    """``path`` and the folders up to two levels below it that hold a ``model.zip``."""
    out = []
    base = path.rstrip(os.sep).count(os.sep)
    for root, dirs, files in os.walk(path):
        dirs.sort()
        if root.count(os.sep) - base >= 2:
            dirs[:] = []
        if LEGACY_FILES[0] in files:
            out.append(root)
    return out


def main(args: Args) -> list[str]:
    if not args.paths:
        raise ValueError("--paths: give at least one model or run folder")
    if not args.trust_pickle:
        raise ValueError("--trust-pickle is required: converting unpickles model.zip and vecnormalize.pkl, which "
                         "runs any code they hold; pass it only for folders you made or trust")
    done = []
    for path in args.paths:
        if not os.path.isdir(path):
            raise FileNotFoundError(f"--paths: no folder {path!r}")
        folders = legacy_folders(path)
        if not folders:
            print(f"{path}: nothing to convert (no {LEGACY_FILES[0]})")
        for folder in folders:
            manifest = convert_legacy_folder(folder, keep_pickle=args.keep_pickle)
            print(f"{folder}: converted ({', '.join(manifest['files'])})")
            done.append(folder)
    return done


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)))
