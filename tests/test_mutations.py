"""The mutation tool's stale check (``python tools/mutate.py check``), on a table made here: an entry
whose text occurs once applies, and one whose text is gone, repeated or whose test file is missing is
reported stale.  The project's own table is checked by the tool, not here, so that moving a line of a
mutated snippet fails no test."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mutate", ROOT / "tools" / "mutate.py")
mutate = importlib.util.module_from_spec(_spec)
sys.modules["mutate"] = mutate  # dataclasses look their module up
_spec.loader.exec_module(mutate)


def test_the_check_reports_exactly_the_stale_entries(tmp_path, capsys):
    pkg = tmp_path / mutate.PKG
    pkg.mkdir()
    (pkg / "m.py").write_text("x = 1\ny = 2\ny = 2\n")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_m.py").write_text("")
    rows = [
        ("applies", "m.py", "x = 1", "x = 0", ["tests/test_m.py::test_x"]),
        ("gone", "m.py", "z = 3", "z = 0", ["tests/test_m.py"]),
        ("twice", "m.py", "y = 2", "y = 0", ["tests/test_m.py"]),
        ("no test", "m.py", "x = 1", "x = 2", ["tests/test_none.py"]),
        ("no file", "n.py", "x = 1", "x = 2", ["tests/test_m.py"]),
    ]
    table = [mutate.Mutation(*row) for row in rows]
    why = {m.name: mutate.stale(m, root=tmp_path) for m in table}
    assert why == {
        "applies": None,
        "gone": "its original text occurs 0 times in m.py",
        "twice": "its original text occurs 2 times in m.py",
        "no test": "it names no existing test file (['tests/test_none.py'])",
        "no file": "n.py does not exist",
    }


def test_the_table_file_loads_into_mutations(tmp_path):
    path = tmp_path / "t.json"
    row = {"name": "a", "file": "td3.py", "original": "x", "mutated": "y", "tests": ["tests/test_td3.py"]}
    path.write_text(json.dumps([row]))
    assert mutate.load(path) == [mutate.Mutation("a", "td3.py", "x", "y", ["tests/test_td3.py"])]


_spec2 = importlib.util.spec_from_file_location("mutmut_module", ROOT / "tools" / "mutmut_module.py")
mutmut_module = importlib.util.module_from_spec(_spec2)
_spec2.loader.exec_module(mutmut_module)


def test_the_mutmut_work_copy_mutates_the_units_and_copies_all_the_rest(tmp_path):
    # pkg/a.py and pkg/sub/ mutated: everything else at each level of their paths is copied whole, and
    # nothing that holds a unit is (mutmut would overwrite its mutants with the originals)
    for f in [
        "pkg/a.py",
        "pkg/b.py",
        "pkg/sub/c.py",
        "pkg/sub/d.py",
        "pkg/other/e.py",
        "top.toml",
        "tests/t.py",
    ]:
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("")
    units = ["pkg/a.py", "pkg/sub"]
    assert mutmut_module.others(tmp_path, units) == ["pkg/b.py", "pkg/other", "top.toml"]
    assert mutmut_module.files(tmp_path, "pkg/sub") == ["pkg/sub/c.py", "pkg/sub/d.py"]
    assert mutmut_module.files(tmp_path, "pkg/a.py") == ["pkg/a.py"]


def test_the_mutmut_samples_are_spread_and_the_held_out_one_is_disjoint():
    names = [f"m{i:03d}" for i in range(335)]
    first, held_out = mutmut_module.spread(names, 20), mutmut_module.spread(names, 20, held_out=True)
    assert first[:3] == ["m000", "m016", "m032"] and held_out[:3] == [
        "m008",
        "m024",
        "m040",
    ]  # step 335 // 20
    assert len(first) == len(held_out) == 20 and not set(first) & set(held_out)
    assert mutmut_module.spread(names[:5], 20) == names[:5]  # fewer than asked: all of them
    ten = mutmut_module.spread(names, 20, held_out=True, take=10)
    assert ten == held_out[::2] and not set(ten) & set(first)  # 10 of the held-out 20, still disjoint


def test_a_random_sample_is_uniform_reproducible_and_named_for_its_seed():
    names = [f"m{i:03d}" for i in range(300)]
    draw = mutmut_module.random_sample(names, 7, seed=21)
    assert draw == mutmut_module.random_sample(list(reversed(names)), 7, seed=21)  # order-free
    assert len(set(draw)) == 7 and draw == sorted(draw) and set(draw) <= set(names)
    assert draw != mutmut_module.random_sample(names, 7, seed=22)
    assert mutmut_module.random_sample(names[:3], 7, seed=21) == names[:3]  # fewer than asked: all
    # uniform: over many seeds each name is drawn about 7/300 of the time (binomial, 6 sigma)
    counts = np.zeros(300)
    for seed in range(3000):
        counts[[int(n[1:]) for n in mutmut_module.random_sample(names, 7, seed)]] += 1
    expected = 3000 * 7 / 300
    assert np.abs(counts - expected).max() < 6 * np.sqrt(expected)
    assert mutmut_module.unit_name("sb3_photonic_snn/cli/checks.py", 7, seed=21) == "checks_random7_seed21"


def test_a_mutants_change_is_its_lines_against_the_original_function():
    source = (
        "def x_f__mutmut_orig(a):\n    b = a + 1\n    return b\n\n"
        "def x_f__mutmut_1(a):\n    b = a - 1\n    return b\n"
    )
    found = mutmut_module.functions(source)
    assert mutmut_module.change(found, "x_f__mutmut_1") == "-    b = a + 1\n+    b = a - 1"
