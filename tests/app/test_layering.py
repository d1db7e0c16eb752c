"""Pages stay thin: they import only streamlit, ui and core, do no array maths and stay short."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = sorted((ROOT / "pages").glob("*.py"))
ALLOWED_ROOTS = {"streamlit", "ui", "core", "__future__"}
MAX_PAGE_LINES = 80


def _import_roots(tree: ast.AST) -> set[str]:
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            roots.add((node.module or "").split(".")[0] if node.level == 0 else ".")
    return roots


def test_there_are_pages():
    assert {p.stem for p in PAGES} >= {"detect", "teach", "evaluate"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_page_imports_only_streamlit_ui_core(page: Path):
    roots = _import_roots(ast.parse(page.read_text(encoding="utf-8")))
    assert roots <= ALLOWED_ROOTS, roots - ALLOWED_ROOTS


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_page_does_no_array_arithmetic(page: Path):
    tree = ast.parse(page.read_text(encoding="utf-8"))
    # Arithmetic belongs in core; a page may only compare (`if x is None`) and call.
    arithmetic = [
        f"line {node.lineno}"
        for node in ast.walk(tree)
        if isinstance(node, (ast.BinOp, ast.AugAssign, ast.Subscript))
    ]
    assert not arithmetic, arithmetic


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_page_is_short(page: Path):
    assert len(page.read_text(encoding="utf-8").splitlines()) <= MAX_PAGE_LINES


def test_only_ui_cache_defines_streamlit_caches():
    offenders = []
    for path in [
        ROOT / "app.py",
        *PAGES,
        *(ROOT / "ui").glob("*.py"),
        *(ROOT / "core").rglob("*.py"),
    ]:
        if path.name == "cache.py" and path.parent.name == "ui":
            continue
        text = path.read_text(encoding="utf-8")
        if "st.cache_data" in text or "st.cache_resource" in text:
            offenders.append(path.relative_to(ROOT).as_posix())
    assert offenders == []


def test_core_never_imports_streamlit():
    offenders = [
        path.relative_to(ROOT).as_posix()
        for path in (ROOT / "core").rglob("*.py")
        if "streamlit" in _import_roots(ast.parse(path.read_text(encoding="utf-8")))
    ]
    assert offenders == []


def test_app_builds_navigation_from_its_page_registry():
    tree = ast.parse((ROOT / "app.py").read_text(encoding="utf-8"))
    registered = {
        node.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and node.value.startswith("pages/")
    }
    assert registered == {p.relative_to(ROOT).as_posix() for p in PAGES}
