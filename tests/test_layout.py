"""Meta-tests of the package's layout (STYLE section 1, issue 9), read from the source with ``ast``.

One test per rule and module, so a failure names the module:

- only modules under ``plots/`` import matplotlib, only modules under ``cli/`` import argparse (every import
  counts, also those inside functions; python-control imports matplotlib itself, so the source is read, not
  ``sys.modules``);
- the package's import graph has no cycle at all (imports inside functions, ``if __name__ == "__main__":``
  blocks and ``__main__`` modules count); only ``cli/`` and the jobs' ``__main__`` modules import ``cli``,
  and every job starts one way: ``segway_ocp/<job>/__main__.py`` runs ``cli.<job>.main``;
- no module outside ``cli/`` changes process-wide state: no ``os.chdir``, ``os.umask``, ``signal.signal``,
  ``sys.unraisablehook`` / ``sys.excepthook`` assignment;
- no function over ``MAX_FUNCTION_LINES`` lines, no module over ``MAX_MODULE_LINES``;
- every public function, class and method has a docstring; a public function that takes physical quantities
  names their units. The checkable rule: if a parameter is annotated ``float`` (or ``float | None``) or has a
  name from ``PHYSICAL_NAMES``, the docstring must hold a bracketed unit such as ``[m/s]`` / ``[N m]`` / ``[-]``
  or the word "dimensionless";
- no keyword is silently ignored (python-control's ``kwargs_test`` in spirit): every parameter of a public
  function occurs in its body (``del name`` counts: it is explicit).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "segway_ocp"
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 600
PHYSICAL_NAMES = {"speed", "dt", "duration", "theta0", "x0", "u_ff", "length", "height", "sample_time",
                  "omega", "n0", "n_min", "n_max", "t", "s", "speed_kmh", "duration_s", "dt_s", "fall_angle",
                  "smoothing", "lead_in", "radius"}
_UNIT = re.compile(r"\[[^\]\n]{1,30}\]|dimensionless")


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _tree(name: str) -> ast.Module:
    return ast.parse(MODULES[name].read_text(encoding="utf-8"), filename=str(MODULES[name]))


def _is_main_block(node) -> bool:
    if not isinstance(node, ast.If):
        return False
    t = node.test
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__"
            and len(t.comparators) == 1 and isinstance(t.comparators[0], ast.Constant)
            and t.comparators[0].value == "__main__")


def _imports(tree: ast.Module, *, skip_main: bool):
    """Every Import / ImportFrom node, also inside functions; optionally not inside a __main__ block."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if skip_main and _is_main_block(node):
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _external_roots(name: str) -> set[str]:
    roots = set()
    for node in _imports(_tree(name), skip_main=False):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def _resolve(name: str, node: ast.ImportFrom | ast.Import) -> set[str]:
    """Package modules an import statement of module ``name`` loads (a package's __init__ counts as itself)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names if a.name in MODULES}
    is_pkg = MODULES[name].name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    if node.level:
        base = base[:len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if not target.startswith("segway_ocp"):
        return set()
    out = set()
    for alias in node.names:
        sub = f"{target}.{alias.name}"
        if sub in MODULES:
            out.add(sub)  # from package import module
        elif target in MODULES:
            out.add(target)
    return out


#: modules whose ``if __name__ == "__main__":`` block still runs the command line (a circle through cli/), left
#: for the closed-loop rewrite (issue 18): ``simulate`` becomes a package with a ``__main__`` module as the
#: other jobs. Their blocks are left out of the graph; ``test_pending_main_blocks_are_still_pending`` fails
#: once one is gone, so the list cannot outlive them.
PENDING_MAIN_BLOCKS: set = set()


def _graph() -> dict[str, set[str]]:
    return {name: set().union(*[_resolve(name, n) for n in _imports(_tree(name),
                                                                    skip_main=name in PENDING_MAIN_BLOCKS)])
            - {name} for name in MODULES}


def _is_cli(name: str) -> bool:
    return name == "segway_ocp.cli" or name.startswith("segway_ocp.cli.")


def _jobs() -> tuple[str, ...]:
    """The jobs ``python -m segway_ocp`` lists (its ``JOBS``), read from the source."""
    for node in _tree("segway_ocp.__main__").body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "JOBS" for t in node.targets):
            return tuple(ast.literal_eval(node.value))
    raise AssertionError("segway_ocp/__main__.py defines no JOBS")


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def _public_functions(tree: ast.Module):
    """(qualified name, node) of public module-level functions, classes, and public methods of public classes."""
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
            yield node.name, node
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            yield node.name, node
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)) and not item.name.startswith("_"):
                    yield f"{node.name}.{item.name}", item


def _params(fn) -> list[ast.arg]:
    a = fn.args
    params = a.posonlyargs + a.args + a.kwonlyargs + ([a.vararg] if a.vararg else []) + (
        [a.kwarg] if a.kwarg else [])
    return [p for p in params if p.arg not in ("self", "cls")]


def _is_float(annotation) -> bool:
    return annotation is not None and re.fullmatch(r"float( \| None)?|None \| float|Optional\[float\]",
                                                   ast.unparse(annotation)) is not None


# ----------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(MODULES))
def test_matplotlib_only_in_plots_and_argparse_only_in_cli(name):
    roots = _external_roots(name)
    if "matplotlib" in roots:
        assert name.startswith("segway_ocp.plots"), f"{name} imports matplotlib (only plots/ may)"
    if "argparse" in roots:
        assert name.startswith("segway_ocp.cli"), f"{name} imports argparse (only cli/ may)"


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


@pytest.mark.parametrize("name", sorted(n for n in MODULES if not _is_cli(n) and not n.endswith(".__main__")))
def test_only_cli_and_main_modules_import_cli(name):
    """The library never imports the command line (``__main__`` blocks included): cli/ sits on top."""
    bad = sorted(t for n in _imports(_tree(name), skip_main=name in PENDING_MAIN_BLOCKS) for t in _resolve(name, n)
                 if _is_cli(t))
    assert not bad, f"{name} imports {', '.join(bad)} (only cli/ and the jobs' __main__ modules may)"


def test_pending_main_blocks_are_still_pending():
    for name in PENDING_MAIN_BLOCKS:
        blocks = [node for node in _tree(name).body if _is_main_block(node)]
        assert blocks, f"{name} has no __main__ block any more: remove it from PENDING_MAIN_BLOCKS"


@pytest.mark.parametrize("job", _jobs())
def test_every_job_starts_one_way(job):
    """``python -m segway_ocp.<job>``: a ``__main__`` module whose only package import is ``cli.<job>``'s main."""
    if f"segway_ocp.{job}" in PENDING_MAIN_BLOCKS:
        pytest.skip(f"segway_ocp.{job} still starts from its __main__ block (PENDING_MAIN_BLOCKS)")
    name = f"segway_ocp.{job}.__main__"
    assert name in MODULES, f"no {name.replace('.', '/')}.py"
    tree = _tree(name)
    froms = [n for n in _imports(tree, skip_main=False) if isinstance(n, ast.ImportFrom)]
    assert [(n.module, n.level, [a.name for a in n.names]) for n in froms] == [(f"cli.{job}", 2, ["main"])]
    blocks = [node for node in tree.body if _is_main_block(node)]
    assert len(blocks) == 1 and ast.unparse(blocks[0].body[0]) == "sys.exit(main())"
    assert f"segway_ocp.cli.{job}" in MODULES and "main" in {
        node.name for node in _tree(f"segway_ocp.cli.{job}").body if isinstance(node, ast.FunctionDef)}


#: calls that change state of the whole process (its working folder, file mode mask, signal handlers, hooks)
PROCESS_GLOBAL = {("os", "chdir"), ("os", "fchdir"), ("os", "umask"), ("signal", "signal"),
                  ("sys", "unraisablehook"), ("sys", "excepthook")}


def _process_global(tree: ast.Module) -> list[str]:
    """``module.name`` of every call or assignment in ``tree`` that touches ``PROCESS_GLOBAL``."""
    out = []
    for node in ast.walk(tree):
        targets = [node.func] if isinstance(node, ast.Call) else (node.targets if isinstance(node, ast.Assign) else [])
        for t in targets:
            if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and (t.value.id, t.attr) in PROCESS_GLOBAL:
                out.append(f"{t.value.id}.{t.attr} (line {t.lineno})")
    return sorted(out, key=lambda text: int(text.rsplit(" ", 1)[1][:-1]))  # in line order


@pytest.mark.parametrize("name", sorted(n for n in MODULES if not _is_cli(n)))
def test_no_process_global_state_outside_cli(name):
    """No chdir, umask, signal handler or hook swapped by the library (threads run while it builds and writes)."""
    found = _process_global(_tree(name))
    assert not found, f"{name} changes process-wide state: {', '.join(found)} (only cli/ may handle signals)"


def test_the_process_global_check_sees_calls_and_hooks():
    tree = ast.parse("import os, sys\ndef f():\n    os.umask(0)\n    sys.unraisablehook = print\n")
    assert _process_global(tree) == ["os.umask (line 3)", "sys.unraisablehook (line 4)"]


def test_the_graph_sees_imports_inside_functions():
    """The walker must see an import inside a function (the way cycles used to be hidden)."""
    tree = ast.parse("def f():\n    from .lqr import design_lqr\n")
    nodes = list(_imports(tree, skip_main=True))
    assert len(nodes) == 1 and _resolve("segway_ocp.model", nodes[0]) == {"segway_ocp.lqr"}
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]
    # a __main__ block's import counts unless asked not to, and resolves from a package's __main__ module
    tree = ast.parse('if __name__ == "__main__":\n    from .cli.lqr import main\n')
    assert [_resolve("segway_ocp.model", n) for n in _imports(tree, skip_main=False)] == [{"segway_ocp.cli.lqr"}]
    assert list(_imports(tree, skip_main=True)) == []
    node = ast.parse("from ..cli.lqr import main\n").body[0]
    assert _resolve("segway_ocp.lqr.__main__", node) == {"segway_ocp.cli.lqr"}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_short_functions_and_modules(name):
    text = MODULES[name].read_text(encoding="utf-8")
    n_lines = text.count("\n")
    assert n_lines <= MAX_MODULE_LINES, f"{name} has {n_lines} lines (at most {MAX_MODULE_LINES})"
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines)" for node in ast.walk(_tree(name))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{name}: functions over {MAX_FUNCTION_LINES} lines: {', '.join(long)}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_public_names_have_docstrings_with_units(name):
    missing, no_units = [], []
    for qual, node in _public_functions(_tree(name)):
        doc = ast.get_docstring(node)
        if not doc:
            missing.append(qual)
            continue
        if isinstance(node, ast.ClassDef):
            continue
        physical = [p.arg for p in _params(node) if p.arg in PHYSICAL_NAMES or _is_float(p.annotation)]
        if physical and not _UNIT.search(doc):
            no_units.append(f"{qual} ({', '.join(physical)})")
    assert not missing, f"{name}: public names without a docstring: {', '.join(missing)}"
    assert not no_units, f"{name}: docstrings naming no unit for physical parameters: {', '.join(no_units)}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_keyword_is_silently_ignored(name):
    ignored = []
    for qual, node in _public_functions(_tree(name)):
        if isinstance(node, ast.ClassDef):
            continue
        used = {n.id for stmt in node.body for n in ast.walk(stmt) if isinstance(n, ast.Name)}
        ignored += [f"{qual}({p.arg})" for p in _params(node) if p.arg not in used]
    assert not ignored, f"{name}: parameters never used in the body: {', '.join(ignored)}"


def test_the_unit_rule_is_checkable():
    assert _UNIT.search("speed : float\n    Forward speed [m/s].")
    assert _UNIT.search("a gain (dimensionless)")
    assert not _UNIT.search("speed : float\n    Forward speed.")
    fn = ast.parse("def f(x, speed: float = 0.0, *, k: float | None = None):\n    return x\n").body[0]
    assert [p.arg for p in _params(fn) if p.arg in PHYSICAL_NAMES or _is_float(p.annotation)] == ["speed", "k"]
