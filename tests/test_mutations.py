"""The planted bugs of ``tools/mutate.py`` still apply: each one's original text occurs exactly once in
its file, so a refactor cannot quietly retire a mutation (the tool stops at the first one that does not
apply, and a full run is too slow for CI)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mutate", ROOT / "tools" / "mutate.py")
mutate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mutate)


@pytest.mark.parametrize("mutation", mutate.MUTATIONS, ids=lambda m: m[0])
def test_every_planted_bug_still_applies_once(mutation):
    name, rel, original, mutated, tests = mutation
    assert original != mutated and tests
    assert (ROOT / mutate.PKG / rel).read_text().count(original) == 1, f"{name}: rewrite it for today's {rel}"
    for test in tests:  # the tests it names exist
        assert (ROOT / test.split("::")[0]).is_file(), test
