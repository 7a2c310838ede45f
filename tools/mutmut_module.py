"""Mutation testing of modules with mutmut 3, outside CI, on a copy of the committed tree.

    pip install -e '.[mutation]'
    python tools/mutmut_module.py sb3_photonic_snn/safe_zip.py [MORE ...] [--work /tmp/mutmut] [--sample K]
        [--held-out]

Each argument is a file of the package or a folder of it (a unit: ``sb3_photonic_snn/photonics`` is every
file in it); all of them are mutated in one work copy, so one "stats" run of the suite serves them all.
mutmut (https://mutmut.readthedocs.io) writes the mutants (every mutated function behind a trampoline
that an environment variable switches) and maps each function to the tests that reach it (its "stats"
run of the suite).  Two things are ours:

* **Some modules.** mutmut's config cannot say "mutate these modules and copy the rest": ``also_copy``
  of the package folder would overwrite the mutants, so the work copy's config lists every sibling at
  each level of the modules' paths that holds none of them.
* **A fresh pytest process per mutant.** mutmut 3.3 runs each mutant in a fork of the process that ran
  the suite before; here that reports mutants as killed whose tests pass when run on their own (e.g.
  ``_check_whole__mutmut_32``: 30 tests, all pass), so its kills cannot be trusted.  Each mutant's
  tests run instead as ``MUTANT_UNDER_TEST=NAME python -m pytest -x TESTS`` (fastest first).  mutmut 3.3
  also reads ``item._nodeid``, which pytest 9 no longer sets (the same break as pytest-benchmark issue
  321): a three-line plugin, loaded with ``-p``, gives it back.

The tests run with ``-m "not slow or heavy"`` (the quick suite and the in-process tests over about 3 s),
without ``tests/test_docs.py`` (it reads docstrings and signatures, which the trampolines hide).  Writes
``{out}/{unit}.json`` per unit (a file's stem or a folder's name, with ``_sampleK``): the status counts
(killed, survived, no tests: a mutant no test reaches), the score (killed over all checked), every
survivor's diff, and the wall times (the stats run is shared by the units of one call).  ``--sample K``
checks K mutants spread over each unit (a quick estimate); ``--held-out`` takes the K halfway between
those (``_heldoutK``): none of them was seen when the tests for the first sample's survivors were
written, so it measures the suite afresh (``--take M``: M of those K, evenly spread).  ``--random SEED``
draws the K at random instead (``_randomK_seedS``): an unbiased estimate of the whole unit, the same draw
for the same mutants and seed.  Survivors are triaged on ``docs/benchmarks/mutation.md``: a test that
kills each, or why it is equivalent.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import json
import os
import random
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHIM = "mutmut_pytest9"
SHIM_CODE = """def pytest_collection_modifyitems(items):
    for item in items:
        item._nodeid = item.nodeid
"""
# tests/test_docs.py reads the functions' signatures and docstrings, which mutmut's trampolines replace
ADDOPTS = f'-m "not slow or heavy" -p no:cacheprovider -p {SHIM} -W ignore --ignore=tests/test_docs.py'
# mutmut's own steps, on its pinned version (3.3.0): the mutants and the tests of each function
PREPARE = """
import os, sys
import mutmut, mutmut.__main__ as mm
mm.ensure_config_loaded()
os.environ["MUTANT_UNDER_TEST"] = "mutant_generation"
os.makedirs("mutants", exist_ok=True)
mm.copy_src_dir()
mm.create_mutants(1)
mm.copy_also_copy_files()
sys.path.insert(0, os.path.abspath("mutants"))
runner = mm.PytestRunner()
runner.prepare_main_test_run()
mm.collect_or_load_stats(runner)
"""


def prepare(units: list[str], work: Path) -> None:
    """A clean copy of the committed tree in ``work`` with mutmut's config for ``units``."""
    if work.exists():
        shutil.rmtree(work)
    subprocess.run(["git", "clone", "-q", str(ROOT), str(work)], check=True)
    for unit in units:
        if not files(work, unit):
            raise SystemExit(f"{unit} is neither a .py file nor a folder of them in the committed checkout")
    (work / f"{SHIM}.py").write_text(SHIM_CODE)
    config = {"paths_to_mutate": units, "also_copy": others(work, units)}
    with open(work / "pyproject.toml", "a") as f:  # JSON lists are TOML arrays
        f.write("\n[tool.mutmut]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in config.items()))


def files(work: Path, unit: str) -> list[str]:
    """The .py files of a unit (itself, or those under its folder), relative to ``work``."""
    path = work / unit
    found = [path] if path.is_file() and path.suffix == ".py" else sorted(path.rglob("*.py"))
    return [str(f.relative_to(work)) for f in found if "__pycache__" not in f.parts]


def others(work: Path, units: list[str]) -> list[str]:
    """Everything beside the units' paths at each level of them that holds none of them (whole folders
    where they do not): mutmut copies these after writing the mutants, into folders that must exist."""
    paths = [Path(u).parts for u in units]
    out = set()
    for parts in paths:
        for depth in range(len(parts)):
            for entry in work.joinpath(*parts[:depth]).iterdir():
                rel = entry.relative_to(work).parts
                holds = any(p[: len(rel)] == rel or rel[: len(p)] == p for p in paths)
                if not holds and rel[0] not in (".git", "tests") and "__pycache__" not in rel:
                    out.add(str(Path(*rel)))
    return sorted(out)


def unit_name(unit: str, sample: int, held_out: bool = False, take: int = 0, seed: int | None = None) -> str:
    if not sample:
        return Path(unit).stem
    if seed is not None:
        return f"{Path(unit).stem}_random{sample}_seed{seed}"
    return Path(unit).stem + (f"_heldout{take or sample}" if held_out else f"_sample{sample}")


def spread(names: list[str], k: int, held_out: bool = False, take: int = 0) -> list[str]:
    """``k`` of ``names`` evenly spread; ``held_out``: those halfway between them (disjoint when
    there are at least ``2 k``); ``take``: only that many of the ``k``, evenly spread."""
    step = max(1, len(names) // k)
    picked = names[step // 2 if held_out else 0 :: step][:k]
    return picked[:: max(1, len(picked) // take)][:take] if take else picked


def random_sample(names: list[str], k: int, seed: int) -> list[str]:
    """``k`` of ``names`` drawn uniformly without replacement (all when fewer), in name order: an
    unbiased estimate of the whole unit's score, whichever mutants earlier samples checked."""
    return sorted(random.Random(seed).sample(sorted(names), min(k, len(names))))


def functions(source: str) -> dict[str, list[str]]:
    """Every function of mutmut's mutants file by name, its lines with the name taken out."""
    lines = source.splitlines()  # sliced by line numbers: get_source_segment rescans the file per node
    found = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            body = lines[
                node.lineno - 1 : node.end_lineno
            ]  # cut at the node's columns, as get_source_segment
            body[-1] = body[-1].encode()[: node.end_col_offset].decode()  # offsets count UTF-8 bytes
            body[0] = body[0].encode()[node.col_offset :].decode().replace(node.name, "F", 1)  # the def line
            found[node.name] = body
    return found


def change(functions: dict[str, list[str]], name: str) -> str:
    """The lines a mutant changes, as ``-``/``+`` lines: its function against the original
    (``NAME__mutmut_orig``).  (``mutmut show`` does the same from a fresh process per mutant, a minute
    each on a busy machine.)"""
    original = functions.get(name.rsplit("__mutmut_", 1)[0] + "__mutmut_orig", [])
    diff = difflib.unified_diff(original, functions.get(name, []), lineterm="", n=0)
    return "\n".join(line for line in diff if line[:1] in "+-" and line[:3] not in ("+++", "---"))


def run_mutant(mutants: Path, name: str, tests: list[str], env: dict) -> str:
    """``killed``, ``survived`` or ``no tests``: the mutant's tests in a fresh process."""
    if not tests:
        return "no tests"
    command = [sys.executable, "-m", "pytest", "-x", "-q", *tests]
    result = subprocess.run(command, cwd=mutants, env={**env, "MUTANT_UNDER_TEST": name}, capture_output=True)
    return {0: "survived", 5: "no tests"}.get(result.returncode, "killed")


def check_unit(unit: str, mutants: Path, stats: dict, env: dict, args: argparse.Namespace) -> dict:
    """Run the (sampled) mutants of one unit; its record for the json file."""
    t0 = time.perf_counter()
    metas = {f: json.loads((mutants / f"{f}.meta").read_text()) for f in files(mutants, unit)
             if (mutants / f"{f}.meta").is_file()}  # fmt: skip
    names = sorted(n for meta in metas.values() for n in meta["exit_code_by_key"])
    total = len(names)
    if args.sample and args.random is not None:
        names = random_sample(names, args.sample, args.random)
    elif args.sample:
        names = spread(names, args.sample, args.held_out, args.take)
    by_function, duration = stats["tests_by_mangled_function_name"], stats["duration_by_test"]
    status = {}
    for i, name in enumerate(names):
        tests = sorted(by_function.get(name.rsplit("__mutmut_", 1)[0], []), key=lambda t: duration.get(t, 0))
        status[name] = run_mutant(mutants, name, tests, env)
        print(f"{unit} {i + 1}/{len(names)} {status[name]:9s} {name}", flush=True)
    survivors = sorted(n for n, s in status.items() if s != "killed")
    found = {}
    for f, meta in metas.items():  # only the files that hold a survivor: a mutants file can be megabytes
        if any(n in meta["exit_code_by_key"] for n in survivors):
            found.update(functions((mutants / f).read_text()))
    counts = Counter(status.values())
    return {
        "module": unit,
        "mutants": total,
        "checked": len(names),
        "checked_names": names,
        "counts": dict(counts),
        "score": counts["killed"] / max(1, len(names)),
        "wall_s": {"mutants": round(time.perf_counter() - t0)},
        "survivors": {n: change(found, n.rsplit(".", 1)[-1]) for n in survivors},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "units", nargs="+", help="files or folders of the package, e.g. sb3_photonic_snn/safe_zip.py"
    )
    p.add_argument("--work", default="/tmp/mutmut")
    p.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "mutation"))
    p.add_argument(
        "--sample", type=int, default=0, help="check only this many mutants of each unit, evenly spread"
    )
    p.add_argument("--held-out", action="store_true", help="the sample halfway between --sample's")
    p.add_argument("--take", type=int, default=0, help="with --held-out: check only this many of them")
    p.add_argument(
        "--random",
        type=int,
        default=None,
        metavar="SEED",
        help="with --sample K: K mutants drawn at random with this seed (_randomK_seedS)",
    )
    p.add_argument(
        "--deselect",
        action="append",
        default=[],
        metavar="TEST",
        help="a test id left out of every run (one the committed tree is known to fail)",
    )
    p.add_argument("--reuse", action="store_true", help="keep a work copy that has its mutants and stats")
    args = p.parse_args()
    units = [u.rstrip("/") for u in args.units]
    work = Path(args.work) / "+".join(Path(u).stem for u in units)
    mutants = work / "mutants"
    addopts = " ".join([ADDOPTS, *(f"--deselect={t}" for t in args.deselect)])
    env = {**os.environ, "PYTEST_ADDOPTS": addopts, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    if not (args.reuse and (mutants / "mutmut-stats.json").is_file()):
        prepare(units, work)
        subprocess.run([sys.executable, "-c", PREPARE], cwd=work, env=env, check=True)
    prepared = round(time.perf_counter() - t0)
    stats = json.loads((mutants / "mutmut-stats.json").read_text())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for unit in units:
        record = check_unit(unit, mutants, stats, env, args)
        record["wall_s"]["stats"] = prepared
        record["wall_s"]["stats_shared_with"] = [u for u in units if u != unit]
        (out / f"{unit_name(unit, args.sample, args.held_out, args.take, args.random)}.json").write_text(
            json.dumps(record, indent=1)
        )
        print(json.dumps({k: v for k, v in record.items() if k != "survivors"}, indent=1), flush=True)


if __name__ == "__main__":
    main()
