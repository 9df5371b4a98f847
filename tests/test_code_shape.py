"""The shape of the code (issue 16): no module over 500 lines, no function over 80 lines, in ``hwdisplay/`` and
``drivers/``.

A module's length is its count of newlines; a function's is ``end_lineno - lineno + 1`` of its ``def`` (the
decorators left out, nested functions measured on their own as well as within their parent).

The one exception is an argument-parser builder: a function whose name starts with ``add_`` or ``_add_``, or is
``build_parser``, and whose body does nothing but build argparse parsers. Its length is the option list's, which
reads best in one place. Its body may hold only

- its docstring, imports and plain assignments (``g = p.add_argument_group(...)``, ``d = Options()``),
- argparse calls as statements: ``add_argument``, ``add_argument_group``, ``add_mutually_exclusive_group``,
  ``add_parser``, ``add_subparsers``, ``set_defaults``, or calls of other builders (names as above),
- ``return NAME`` (the parser it built),
- ``if`` and ``for`` statements whose bodies keep the same rule;

so a builder that also runs, checks or loops (``while``, ``try``, ``with``, any other call as a statement) is
measured like every other function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("hwdisplay", "drivers")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
PARSER_CALLS = frozenset({"add_argument", "add_argument_group", "add_mutually_exclusive_group", "add_parser",
                          "add_subparsers", "set_defaults"})

MODULES = sorted(path for folder in FOLDERS for path in (ROOT / folder).rglob("*.py"))


def _builder_name(name: str) -> bool:
    return name.startswith(("add_", "_add_")) or name == "build_parser"


def _callee(call: ast.Call) -> str:
    func = call.func
    return func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""


def _builds_only(statements: list[ast.stmt]) -> bool:
    """Whether ``statements`` do nothing but build argparse parsers (the rule of the module's docstring)."""
    for statement in statements:
        if isinstance(statement, (ast.Import, ast.ImportFrom, ast.Assign, ast.AnnAssign, ast.Pass)):
            continue
        if isinstance(statement, ast.Expr) and isinstance(statement.value, ast.Constant):
            continue  # the docstring
        if isinstance(statement, ast.Expr) and isinstance(statement.value, ast.Call):
            name = _callee(statement.value)
            if name in PARSER_CALLS or _builder_name(name):
                continue
            return False
        if isinstance(statement, ast.Return) and (statement.value is None or isinstance(statement.value, ast.Name)):
            continue
        if isinstance(statement, (ast.If, ast.For)) and _builds_only(statement.body) and _builds_only(
                statement.orelse):
            continue
        return False
    return True


def is_parser_builder(function: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """Whether ``function`` is an argument-parser builder, exempt from the function length limit."""
    return (isinstance(function, ast.FunctionDef) and _builder_name(function.name)
            and _builds_only(function.body))


def long_functions(source: str) -> list[str]:
    """``name (N lines, line L)`` for every function of ``source`` over the limit that is not a parser builder."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION_LINES and not is_parser_builder(node):
                out.append(f"{node.name} ({length} lines, line {node.lineno})")
    return out


def _ids(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_the_walk_finds_the_modules():
    names = {_ids(path) for path in MODULES}
    assert {"hwdisplay/cli.py", "hwdisplay/io/images.py", "drivers/backlight/driver.py"} <= names


@pytest.mark.parametrize("path", MODULES, ids=_ids)
def test_no_module_over_500_lines(path):
    lines = path.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_MODULE_LINES, f"{_ids(path)}: {lines} lines (at most {MAX_MODULE_LINES})"


@pytest.mark.parametrize("path", MODULES, ids=_ids)
def test_no_function_over_80_lines(path):
    assert long_functions(path.read_text(encoding="utf-8")) == [], f"{_ids(path)}: over {MAX_FUNCTION_LINES} lines"


def _function(name: str, body: list[str]) -> str:
    """A function ``name`` of ``body`` lines padded with ``add_argument`` calls to over the limit."""
    padding = [f'    p.add_argument("--option-{i}", type=int, help="an option")' for i in range(MAX_FUNCTION_LINES)]
    return "\n".join([f"def {name}(p):", '    """Options."""', *padding, *body]) + "\n"


@pytest.mark.parametrize("name", ["add_options", "_add_options", "build_parser"])
def test_a_long_parser_builder_is_exempt(name):
    body = ["    import argparse", "    g = p.add_argument_group('more')", "    if p:",
            "        g.add_argument('--x', default=argparse.SUPPRESS)", "    for q in (p, g):",
            "        add_more(q)", "    p.set_defaults(run=None)", "    return p"]
    assert long_functions(_function(name, body)) == []


@pytest.mark.parametrize(("name", "body"), [
    ("options", []),  # not a builder's name
    ("add_options", ["    run(p)"]),  # a call that builds no parser
    ("add_options", ["    while p:", "        p.add_argument('--x')"]),
    ("add_options", ["    try:", "        p.add_argument('--x')", "    except ValueError:", "        pass"]),
    ("add_options", ["    if p:", "        p.parse_args()"]),
    ("build_parser", ["    return p.parse_args()"]),
])
def test_a_long_function_that_does_more_than_build_a_parser_is_measured(name, body):
    assert long_functions(_function(name, body)) == [f"{name} ({MAX_FUNCTION_LINES + 2 + len(body)} lines, line 1)"]


def test_short_functions_and_nested_ones_are_measured_on_their_own():
    inner = "\n".join(f"        x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    source = f"def outer():\n    def inner():\n{inner}\n    return inner\n\ndef short():\n    return 1\n"
    assert long_functions(source) == [f"outer ({MAX_FUNCTION_LINES + 3} lines, line 1)",
                                      f"inner ({MAX_FUNCTION_LINES + 1} lines, line 2)"]
