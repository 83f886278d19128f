"""Write the ``.polytopes.json`` of a fixed set of runs, to compare two trees byte for byte.

The 12 solids of the shape library (seed 0, 30k points, 0.3% noise, 1% outliers) and the real files
the tests reconstruct, each with both solvers. Usage::

    python -m benchmarks.snapshot_outputs OUT_DIR [--data ../shared/data] [--solver ea exact]
    python -m benchmarks.snapshot_outputs --compare BEFORE AFTER
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

FILES = ("test_points.vg", "PC93.xyz", "two_intersecting_boxes.ply", "cube.pwn", "PC93_implicit.txt",
         "toy_data.bvg", "test_mesh.ply", "cubes.off", "link0.stl")


def _api():
    """(Config, reconstruct, SOLIDS, sample_surface) wherever this tree keeps them."""
    from polysim.pipeline import Config, reconstruct
    try:
        from polysim.evaluation.shapes import SOLIDS, sample_surface
    except ImportError:
        from polysim.shapes import SOLIDS, sample_surface
    return Config, reconstruct, SOLIDS, sample_surface


def snapshot(out: Path, data: Path, solvers: list[str]) -> None:
    Config, reconstruct, SOLIDS, sample_surface = _api()
    out.mkdir(parents=True, exist_ok=True)
    inputs = [(name, lambda f=factory: sample_surface(f(), 30_000, 0.003, 0.01, random_state=0))
              for name, factory in SOLIDS.items()]
    inputs += [(name, lambda p=data / name: p) for name in FILES if (data / name).exists()]
    for solver in solvers:
        for name, make in inputs:
            target = out / f"{name}.{solver}.polytopes.json"
            try:
                rec = reconstruct(make(), Config(solver=solver), seed=0)
                target.write_text(rec.to_json())
                print(f"{target.name}: {len(rec.polytopes)} parts", flush=True)
            except Exception as exc:  # an error is an output too: it must not change either
                target.write_text(f"error: {type(exc).__name__}: {exc}\n")
                print(f"{target.name}: error {exc}", flush=True)


def compare(before: Path, after: Path) -> int:
    """Print, per file, whether the whole file and its ``polytopes`` part are byte-identical."""
    bad = 0
    names = sorted({p.name for p in before.glob("*.json")} | {p.name for p in after.glob("*.json")})
    for name in names:
        a, b = before / name, after / name
        if not (a.exists() and b.exists()):
            print(f"{name}: only in {'before' if a.exists() else 'after'}")
            bad += 1
            continue
        ta, tb = a.read_bytes(), b.read_bytes()
        if ta == tb:
            print(f"{name}: identical")
            continue
        try:
            ja, jb = json.loads(ta), json.loads(tb)
        except ValueError:
            print(f"{name}: DIFFERENT (not JSON)")
            bad += 1
            continue
        same = json.dumps(ja["polytopes"]) == json.dumps(jb["polytopes"])
        keys = {k for k in set(ja) | set(jb) if ja.get(k) != jb.get(k)}
        only_a, only_b, changed = _config_changes(ja.get("config", {}), jb.get("config", {}))
        print(f"{name}: polytopes {'identical' if same else 'DIFFERENT'}; differing keys {sorted(keys)}"
              + (f"; config only before {only_a}, only after {only_b}, changed {changed}" if "config" in keys else ""))
        bad += not same
    return bad


def _flat(doc: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in doc.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _config_changes(a: dict, b: dict) -> tuple[list[str], list[str], list[str]]:
    """Dotted config keys only in ``a``, only in ``b`` (a section the other lacks as ``name.*``),
    and those whose value changed."""
    fa, fb = _flat(a), _flat(b)

    def short(keys: list[str], other: dict) -> list[str]:
        return sorted({k.split(".")[0] + ".*" if "." in k and k.split(".")[0] not in other else k for k in keys})

    return (short([k for k in fa if k not in fb], b), short([k for k in fb if k not in fa], a),
            sorted(k for k in fa if k in fb and fa[k] != fb[k]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path)
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data")
    ap.add_argument("--solver", nargs="+", default=["ea", "exact"])
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args(argv)
    if args.compare:
        return 1 if compare(*args.compare) else 0
    snapshot(args.out, args.data, args.solver)
    return 0


if __name__ == "__main__":
    sys.exit(main())
