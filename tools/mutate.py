"""A mutation check of our own: apply plausible one-line bugs to the core modules, one at a time, run the
test files that should catch each, and report which survive.  Not part of CI (too slow).

    python tools/mutate.py [--only NAME ...] [--list] [--table FILE]
    python tools/mutate.py check [--table FILE]

The bugs are data, ``tools/mutations.json``: each entry replaces one exact piece of source text
(``original`` by ``mutated`` in ``file``, under ``sb3_photonic_snn/``) and names the ``tests`` that should
catch it.  ``check`` lists the entries whose text no longer occurs exactly once (stale after a refactor:
rewrite them for today's code) and exits 1 if there are any; a run reports such an entry as STALE and
goes on.  The source is always restored.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = "sb3_photonic_snn"
TABLE = Path(__file__).with_name("mutations.json")


@dataclass(frozen=True)
class Mutation:
    """One planted bug: ``original`` becomes ``mutated`` in ``file``; ``tests`` should catch it."""

    name: str
    file: str
    original: str
    mutated: str
    tests: list[str]


def load(table: Path = TABLE) -> list[Mutation]:
    return [Mutation(**row) for row in json.loads(Path(table).read_text())]


def stale(mutation: Mutation, root: Path = ROOT) -> str | None:
    """Why the mutation cannot be applied to today's code, or None when it can."""
    path = root / PKG / mutation.file
    if not path.is_file():
        return f"{mutation.file} does not exist"
    count = path.read_text().count(mutation.original)
    if count != 1:
        return f"its original text occurs {count} times in {mutation.file}"
    if mutation.original == mutation.mutated:
        return "its mutated text is the original"
    missing = [t for t in mutation.tests if not (root / t.split("::")[0]).is_file()]
    if not mutation.tests or missing:
        return f"it names no existing test file ({missing or 'none given'})"
    return None


def run(mutation: Mutation) -> bool:
    """True when the mutation is caught (a test fails)."""
    path = ROOT / PKG / mutation.file
    text = path.read_text()
    try:
        path.write_text(text.replace(mutation.original, mutation.mutated))
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *mutation.tests],
            cwd=ROOT, capture_output=True, text=True, timeout=1200,
        )  # fmt: skip
    finally:
        path.write_text(text)
    return done.returncode != 0


def check(mutations: list[Mutation]) -> int:
    found = [(m.name, why) for m in mutations if (why := stale(m)) is not None]
    for name, why in found:
        print(f"STALE {name}: {why}")
    print(f"{len(mutations) - len(found)} of {len(mutations)} mutations apply")
    return 1 if found else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("command", nargs="?", default="run", choices=["run", "check"])
    p.add_argument("--only", nargs="*", help="names of the mutations to run")
    p.add_argument("--list", action="store_true")
    p.add_argument("--table", type=Path, default=TABLE)
    args = p.parse_args(argv)
    chosen = [m for m in load(args.table) if not args.only or m.name in args.only]
    if args.command == "check":
        return check(chosen)
    if args.list:
        print("\n".join(m.name for m in chosen))
        return 0
    caught = applied = 0
    for m in chosen:
        why = stale(m)
        if why is not None:
            print(f"STALE    {m.name} ({why})", flush=True)
            continue
        t0 = time.perf_counter()
        ok = run(m)
        caught, applied = caught + ok, applied + 1
        seconds = time.perf_counter() - t0
        print(f"{'caught  ' if ok else 'SURVIVED'} {m.name} ({m.file}, {seconds:.0f} s)", flush=True)
    print(f"score: {caught} of {applied} caught ({100 * caught / max(applied, 1):.0f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
