"""Issue 13's house rule: no function over 80 lines, CLI option declarations excepted.

Outside ``mpgpose/cli`` a function's whole extent counts (signature, docstring, body); a CLI
command's ``Annotated`` option declarations make its signature long by design, so there only the
body after the docstring counts.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mpgpose"
MAX_LINES = 80


def _too_long(path: Path, root: Path = PACKAGE.parent) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    cli = path.parent.name == "cli"
    out = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        body = fn.body
        if cli:
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                body = body[1:]
            n = body[-1].end_lineno - body[0].lineno + 1 if body else 0
        else:
            n = fn.end_lineno - fn.lineno + 1
        if n > MAX_LINES:
            out.append(f"{path.relative_to(root)}:{fn.lineno} {fn.name} ({n} lines)")
    return out


def test_no_function_over_80_lines():
    long = [hit for p in sorted(PACKAGE.rglob("*.py")) for hit in _too_long(p)]
    assert not long, "functions over 80 lines:\n" + "\n".join(long)


def test_the_rule_can_fail(tmp_path):
    """81 lines are caught, 80 pass; in a cli/ folder the docstring does not count."""
    (tmp_path / "cli").mkdir()
    for name, body, want in (("a.py", 80, True), ("b.py", 79, False)):
        (tmp_path / name).write_text("def f():\n" + "    x = 1\n" * body)
        assert bool(_too_long(tmp_path / name, tmp_path)) is want, name
    doc = '    """' + "\n" * 10 + '    """\n'
    (tmp_path / "cli" / "c.py").write_text("def f():\n" + doc + "    x = 1\n" * 75)
    assert not _too_long(tmp_path / "cli" / "c.py", tmp_path)
    (tmp_path / "cli" / "d.py").write_text("def f():\n" + "    x = 1\n" * 81)
    assert _too_long(tmp_path / "cli" / "d.py", tmp_path)
