"""Every public class and function of the package, photonics, calibration, callbacks and remote documents
each of its parameters as ``:param NAME:`` (SB3's style, what the API reference renders)."""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path
from typing import Protocol

import pytest

PACKAGES = [
    "sb3_photonic_snn",
    "sb3_photonic_snn.photonics",
    "sb3_photonic_snn.calibration",
    "sb3_photonic_snn.callbacks",
    "sb3_photonic_snn.remote",
]


def _public(name: str):
    module = importlib.import_module(name)
    names = getattr(module, "__all__", None)
    if names is None:  # a module without __all__: what it defines itself
        names = [
            n
            for n, o in vars(module).items()
            if not n.startswith("_") and getattr(o, "__module__", "") == name
        ]
    for n in names:
        obj = getattr(module, n)
        if (inspect.isclass(obj) or inspect.isfunction(obj)) and obj.__module__.startswith(
            "sb3_photonic_snn"
        ):
            if not (
                inspect.isclass(obj) and Protocol in getattr(obj, "__mro__", ())[1:] and obj._is_protocol
            ):
                yield f"{name}.{n}", obj


def _undocumented(obj) -> list[str]:
    doc = inspect.getdoc(obj) or ""
    if inspect.isclass(obj):
        doc += "\n" + (obj.__init__.__doc__ or "")
    try:
        params = inspect.signature(obj).parameters
    except ValueError:  # a builtin's signature (an exception class without __init__ of its own)
        return []
    return [p for p in params if p not in ("self", "cls") and f":param {p}:" not in doc]


PUBLIC = sorted({qual: obj for package in PACKAGES for qual, obj in _public(package)}.items())


def test_the_packages_have_public_names():
    assert len(PUBLIC) >= 40


@pytest.mark.parametrize(("name", "obj"), PUBLIC, ids=[q for q, _ in PUBLIC])
def test_every_parameter_has_its_param_doc(name, obj):
    assert _undocumented(obj) == [], f"{name}: document these as ':param NAME:'"


def test_the_model_flags_a_safe_load_restores_default_as_the_constructor_does():
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.safe_zip import MODEL_FLAGS

    params = inspect.signature(PhotonicSNNTD3.__init__).parameters
    assert {name: params[name].default for name in MODEL_FLAGS} == {n: d for n, (_, d) in MODEL_FLAGS.items()}


def test_the_api_pages_render_sphinx_roles_as_code_names():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "docs" / "hooks.py"
    spec = importlib.util.spec_from_file_location("docs_hooks", path)
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    html = "see :class:<code>~sb3_photonic_snn.photonics.PhotonicBackend</code> and :func:<code>f</code>"
    assert hooks.on_page_content(html, None, None, None) == (
        "see <code>PhotonicBackend</code> and <code>f</code>"
    )


WORK_LOG = re.compile(
    r"/work/|/home/|/tmp/|\b(?:this|last|next|previous|earlier) session\b|\bsession \d+", re.I
)


def test_the_user_pages_hold_no_local_path_and_no_work_log():
    """README, docs and the zoo's pages are for users: no path of the machine that wrote them and no
    account of the work sessions that built them."""
    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", *(p for d in ("docs", "zoo") for p in sorted((root / d).rglob("*.md")))]
    assert len(pages) > 20
    hits = {str(p.relative_to(root)): WORK_LOG.search(p.read_text()) for p in pages}
    found = {page: hit.group(0) for page, hit in hits.items() if hit}
    assert not found
    assert WORK_LOG.search("resumed in session 12") and WORK_LOG.search("see /work/runs/x")
