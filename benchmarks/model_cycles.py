"""Benchmark: the row model's vector loops in cycles, from LLVM's own machine model (llvm-mca).

Wall-clock times of one pass over the rows move by 10-20 % between runs on a shared machine; the
compiled loops do not. This compiles the two model kernels (normal.model_block and
model_block_iono) in a fresh numba cache, takes each of their vectorised loops out of the machine
code, and runs llvm-mca on it for the host's CPU (or --mcpu): cycles an iteration in the steady
state, the resource bound (what the loop would take if no instruction waited for another), and
whether the loop waits on its execution ports or on its dependency chains. Divided by the vector's
width, that is cycles a row: the number to compare before and after a change to the model.

On the reference machine (AMD EPYC, Zen 3, 2026-12-24) the sum fell inside the model's measured
times: 387 cycles a vector of four rows, 31 ns a row at 3.1 GHz, against 30.5-35.5 ns measured
(docs/measured.md, "The model in cycles"). llvm-mca models back-to-back iterations; a block of
BLOCK_ROWS = 8 runs each loop twice, so a loop limited by its dependency chains costs somewhat more
in the solver than here. Not a test: it needs llvm-mca (Debian/Ubuntu: apt install llvm).

    python benchmarks/model_cycles.py [--mcpu znver3] [--ghz 3.1] [--asm DIR]
"""

from __future__ import annotations

import argparse
import atexit
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# numba shows no machine code for functions it loads from its cache: compile into an empty one
os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="ssp_model_cycles_")
atexit.register(shutil.rmtree, os.environ["NUMBA_CACHE_DIR"], True)

import numpy as np  # noqa: E402
from llvmlite import binding as llvm  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenarios import USER_ECEF, exact_rows, iov_orbit, stack  # noqa: E402

from firmware_ref.api import SspSolver  # noqa: E402
from firmware_ref.kernels.ionosphere import klobuchar_set  # noqa: E402
from firmware_ref.kernels.normal import iono_site, model_block, model_block_iono, site  # noqa: E402
from firmware_ref.sizes import BLOCK_ROWS  # noqa: E402

LABEL = re.compile(r"^(\.LBB\S*):")
BACK_JUMP = re.compile(r"^j\w+\s+(\.LBB\S+)$")
PACKED = re.compile(r"\bv?\w+p[sd]\b.*%[xy]mm")   # a packed (vector) floating-point instruction
MIN_PACKED = 20   # a loop with fewer packed instructions is bookkeeping, not the model


def vector_loops(asm: str) -> list[tuple[str, list[str]]]:
    """(label, instructions) of each innermost loop of a listing with at least MIN_PACKED packed
    floating-point instructions, in the listing's order: from a label to a backward jump to it,
    containing no other such loop; of loops that overlap (a loop entered at two labels) the first."""
    labels: dict[str, int] = {}
    ins: list[str] = []
    for line in asm.splitlines():
        s = line.split("#")[0].strip()
        m = LABEL.match(s)
        if m:
            labels[m.group(1)] = len(ins)
        elif s and not s.startswith("."):
            ins.append(s)
    spans = []
    for i, s in enumerate(ins):
        m = BACK_JUMP.match(s)
        if m and labels.get(m.group(1), i + 1) <= i:
            a = labels[m.group(1)]
            if sum(bool(PACKED.search(b)) for b in ins[a:i + 1]) >= MIN_PACKED:
                spans.append((a, i, m.group(1)))
    inner = [x for x in spans if not any(y != x and x[0] <= y[0] and y[1] <= x[1] for y in spans)]
    loops, end = [], -1
    for a, b, label in sorted(inner):
        if a > end:
            loops.append((label, ins[a:b + 1]))
            end = b
    return loops


def mca(body: list[str], mcpu: str, iterations: int = 300) -> dict:
    """llvm-mca's steady state of one loop body: cycles an iteration, the resource bound and the
    shares of its bottleneck analysis."""
    with tempfile.NamedTemporaryFile("w", suffix=".s", delete=False) as f:
        f.write("\n".join(body) + "\n")
    try:
        out = subprocess.run(["llvm-mca", f"-mcpu={mcpu}", f"-iterations={iterations}", "-bottleneck-analysis",
                              f.name], capture_output=True, text=True, check=True).stdout
    finally:
        os.unlink(f.name)

    def share(name):
        m = re.search(name + r":?\s+\[\s*([\d.]+)%", out)
        return float(m.group(1)) if m else 0.0

    return {"cycles": int(re.search(r"Total Cycles:\s+(\d+)", out).group(1)) / iterations,
            "bound": float(re.search(r"Block RThroughput:\s+([\d.]+)", out).group(1)),
            "ports": share("Resource Pressure"), "chains": share("Data Dependencies")}


def width(body: list[str]) -> int:
    """Rows a vector iteration: doubles in the widest register the loop uses."""
    return 8 if any("%zmm" in b for b in body) else 4 if any("%ymm" in b for b in body) else 2


def compiled_kernels() -> dict[str, str]:
    """Machine code of model_block and model_block_iono, compiled for a short exact pass."""
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, np.linspace(100.0, 540.0, 40), with_tropo=True))
    s = SspSolver()
    s.load(meas)
    ws = s.ws
    rx, ry, rz = USER_ECEF
    _h, zenith, dzen_dh, upx, upy, upz, inv_r = site(rx, ry, rz, 1)
    m = np.int64(min(BLOCK_ROWS, int(ws.n_meas)))
    model_block(ws, np.int64(0), np.int64(1), m, rx, ry, rz, zenith, dzen_dh, upx, upy, upz, inv_r)
    model_block_iono(ws, np.int64(0), m, rx, ry, rz, zenith, dzen_dh, upx, upy, upz, inv_r, iono_site(rx, ry, rz),
                     klobuchar_set(s.st), 1.0)
    return {name: next(iter(k.inspect_asm().values()))
            for name, k in (("model_block", model_block), ("model_block_iono", model_block_iono))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mcpu", default=llvm.get_host_cpu_name(),
                    help="the CPU llvm-mca models (default: this host's, as LLVM names it: %(default)s)")
    ap.add_argument("--ghz", type=float, default=None, help="also print ns a row at this clock [GHz]")
    ap.add_argument("--asm", type=Path, default=None, help="write each kernel's machine code into this directory")
    args = ap.parse_args(argv)
    if shutil.which("llvm-mca") is None:
        print("model_cycles: llvm-mca not found (Debian/Ubuntu: apt install llvm)", file=sys.stderr)
        return 2
    print(f"compiling the model's kernels (numba, an empty cache; ~1 min) for llvm-mca -mcpu={args.mcpu} ...",
          flush=True)
    kernels = compiled_kernels()
    for name, asm in kernels.items():
        if args.asm is not None:
            args.asm.mkdir(parents=True, exist_ok=True)
            (args.asm / f"{name}.s").write_text(asm)
        loops = vector_loops(asm)
        if not loops:
            print(f"{name}: no vector loop found (the model did not vectorise on this CPU)")
            continue
        print(f"{name}: {len(loops)} vector loops, in the order the code lays them out")
        print(f"  {'loop':10s} {'instr':>6s} {'rows':>5s} {'cycles':>7s} {'bound':>7s} {'ports %':>8s} "
              f"{'chains %':>9s} {'cycles a row':>13s}")
        total = 0.0
        full = max(width(body) for _label, body in loops)
        for label, body in loops:
            r = mca(body, args.mcpu)
            w = width(body)
            if w == full:
                total += r["cycles"] / w
            note = "" if w == full else "   (a remainder's: not in the total)"
            print(f"  {label:10s} {len(body):6d} {w:5d} {r['cycles']:7.1f} {r['bound']:7.1f} {r['ports']:8.1f} "
                  f"{r['chains']:9.1f} {r['cycles'] / w:13.1f}{note}")
        at = f" = {total / args.ghz:.1f} ns a row at {args.ghz:g} GHz" if args.ghz else ""
        print(f"  total over the {full}-row loops {total:.1f} cycles a row{at}")
    print("(cycles: an iteration in llvm-mca's steady state; bound: its resource bound, no waiting on inputs; "
          "ports / chains: llvm-mca's bottleneck shares)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
