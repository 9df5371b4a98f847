"""The long tests placed at the heads of the worksteal shares (tests/slow_first.py)."""

import ast
from contextlib import suppress
from pathlib import Path
from types import SimpleNamespace

from slow_first import SLOW, order, share_sizes

REFINE = "tests/test_refine.py::test_refine_gains_a_db_where_it_looked_and_loses_nothing_held_out"
CLAIM = "tests/test_claims.py::test_4d_scene_stratified_adaptive_beats_uniform_at_the_same_budget"


def test_share_sizes_are_worksteals_first_distribution():
    assert share_sizes(10, 3) == [3, 3, 4] and share_sizes(1433, 3) == [477, 478, 478] and sum(share_sizes(7, 2)) == 7


def test_the_long_tests_head_the_shares_and_every_test_runs_once():
    ids = ([f"tests/test_a.py::test_{n}" for n in range(20)] + [REFINE, f"{CLAIM}[0]", f"{CLAIM}[1]"]
           + [f"tests/test_render_workers.py::test_{n}" for n in range(3)] + [f"tests/test_z.py::test_{n}" for n in
                                                                               range(10)])
    items = [SimpleNamespace(nodeid=i) for i in ids]
    placed = [item.nodeid for item in order(items, 3)]
    assert sorted(placed) == sorted(ids)
    heads = [0, *[sum(share_sizes(len(ids), 3)[:k]) for k in (1, 2)]]
    # longest first, each to the share with the least: the Ray module (45 s), refine (34 s), then both of the
    # claim's seeds (12.5 s each) on the third share (25 s, still less than refine's)
    assert placed[heads[0]:heads[0] + 3] == [f"tests/test_render_workers.py::test_{n}" for n in range(3)]
    assert placed[heads[1]] == REFINE and SLOW[REFINE] > SLOW[f"{CLAIM}[0]"]
    assert placed[heads[2]:heads[2] + 2] == [f"{CLAIM}[0]", f"{CLAIM}[1]"]
    rest = [i for i in placed if i.startswith(("tests/test_a.py", "tests/test_z.py"))]
    assert rest == [i for i in ids if i.startswith(("tests/test_a.py", "tests/test_z.py"))]  # collected order
    assert order(items, 3) == order(items, 3)  # every worker collects the same order


def _parameter_ids(function: ast.FunctionDef) -> set[str] | None:
    """The ids of ``function``'s literal one-argument ``parametrize`` values (``None``: not parametrized so)."""
    for decorator in function.decorator_list:
        if isinstance(decorator, ast.Call) and ast.unparse(decorator.func).endswith("mark.parametrize"):
            with suppress(ValueError):
                return {str(value) for value in ast.literal_eval(decorator.args[1])}
    return None


def test_every_listed_entry_names_a_test_that_exists():
    """A renamed or removed test would drop out of the order unnoticed (``order`` ignores what it does not find):
    each entry's module, test and parameters are still there (read from the source, nothing collected)."""
    root = Path(__file__).resolve().parent.parent
    for entry in SLOW:
        module, _, test = entry.partition("::")
        assert (root / module).is_file(), entry
        if not test:
            continue
        name, _, parameters = test.partition("[")
        functions = {f.name: f for f in ast.walk(ast.parse((root / module).read_text())) if
                     isinstance(f, ast.FunctionDef)}
        assert name in functions, entry
        if parameters:
            assert parameters.rstrip("]") in (_parameter_ids(functions[name]) or {parameters.rstrip("]")}), entry
