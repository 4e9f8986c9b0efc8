"""The committed results without the code's history: ``results.tar.gz`` of every file git tracks
under ``benchmarks/results``, each ``model.zip`` with its optimizer's moments left out (evaluation
never reads them; the archived model loads and evaluates to the same episodes, and a fork of it
starts its optimizer afresh). Prints the sizes.

    python benchmarks/results_archive.py [--out results.tar.gz]
"""

from __future__ import annotations

import argparse
import io
import subprocess
import tarfile
import zipfile
from pathlib import Path

import torch as th

REPO = Path(__file__).resolve().parents[1]
OPTIMIZER = "policy.optimizer.pth"


def without_optimizer_moments(model_zip: bytes) -> bytes:
    """An SB3 ``model.zip`` whose optimizer state keeps its parameter groups but no per-parameter
    state (Adam's moments), so that SB3 still loads it."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(model_zip)) as source, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == OPTIMIZER:
                state = th.load(io.BytesIO(data), map_location="cpu", weights_only=False)
                buffer = io.BytesIO()
                th.save({"state": {}, "param_groups": state["param_groups"]}, buffer)
                data = buffer.getvalue()
            target.writestr(item, data)
    return out.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "results.tar.gz")
    args = parser.parse_args()
    files = subprocess.run(["git", "ls-files", "benchmarks/results"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    before = 0
    with tarfile.open(args.out, "w:gz") as archive:
        for name in files:
            data = (REPO / name).read_bytes()
            before += len(data)
            if name.endswith("model.zip"):
                data = without_optimizer_moments(data)
            info = tarfile.TarInfo(name)
            info.size = len(data)
            archive.addfile(info, io.BytesIO(data))
    print(f"{args.out}: {len(files)} files, {before / 1e6:.0f} MB as committed, {args.out.stat().st_size / 1e6:.0f} MB archived")


if __name__ == "__main__":
    main()
