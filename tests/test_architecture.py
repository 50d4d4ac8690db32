"""docs/architecture.md checked against the code: the import direction it draws
and the one place its "where to change what" table names for each change."""

import ast
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = os.path.join(ROOT, "dpreplay")
DOC = open(os.path.join(ROOT, "docs", "architecture.md"), encoding="utf-8").read()


def _unit(module: str) -> str:
    """dpreplay.estimators.ekf -> estimators; dpreplay.run -> run; dpreplay -> dpreplay."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "dpreplay"


def _modules():
    for d, _, files in os.walk(PKG):
        for f in files:
            if f.endswith(".py"):
                p = os.path.join(d, f)
                yield p, os.path.relpath(p, ROOT)[:-3].replace(os.sep, ".").removesuffix(".__init__")


def import_edges() -> set:
    """(importing unit, imported unit, file) for every import of the package by
    itself, at the top of a module or inside a function."""
    edges = set()
    for path, mod in _modules():
        src = _unit(mod)
        for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("dpreplay"):
                names = [node.module] if node.module != "dpreplay" else [f"dpreplay.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.startswith("dpreplay")]
            for n in names:
                dst = _unit(n)
                if dst == "__version__":  # from dpreplay import __version__
                    dst = "dpreplay"
                if dst != src:
                    edges.add((src, dst, os.path.relpath(path, ROOT)))
    return edges


def layers() -> dict:
    block = DOC.split("## Import direction", 1)[1].split("```", 2)[1]
    return {u: i for i, line in enumerate(block.strip().splitlines()) for u in line.split()}


def test_imports_go_only_up_the_drawn_layers():
    rank = layers()
    edges = import_edges()
    units = {e[0] for e in edges} | {e[1] for e in edges}
    assert units <= set(rank), f"units the drawing leaves out: {sorted(units - set(rank))}"
    wrong = sorted(f"{f}: {a} (line {rank[a] + 1}) imports {b} (line {rank[b] + 1})"
                   for a, b, f in edges if rank[b] >= rank[a])
    assert not wrong, "\n".join(wrong)


def test_the_drawing_names_only_units_that_exist():
    have = {"dpreplay"} | {n.removesuffix(".py") for n in os.listdir(PKG)
                           if (n.endswith(".py") and n != "__init__.py")
                           or (os.path.isdir(os.path.join(PKG, n)) and n not in ("data", "__pycache__"))}
    assert set(layers()) <= have


def _defined(path: str) -> set:
    """Top-level names a module defines (functions, classes, assignments)."""
    names = set()
    for node in ast.parse(open(path, encoding="utf-8").read()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                names |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
    return names


def table_rows():
    body = DOC.split("## Where to change what", 1)[1]
    rows = [ln for ln in body.splitlines() if ln.startswith("| ") and not ln.startswith("| to change") and "---" not in ln]
    return [(r.split("|")[1].strip(), r.split("|")[2]) for r in rows]


def _claims(cell: str):
    """(path, [names]) for each file the cell names, with the backticked
    identifiers that follow it before the next path."""
    out, cur = [], None
    for tok in re.findall(r"`([^`]+)`", cell):
        if re.search(r"\.(py|toml)$|/$", tok):
            cur = (tok, [])
            out.append(cur)
        elif cur is not None and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", tok):
            cur[1].append(tok)
    return out


def _path(p: str) -> str:
    for base in (ROOT, PKG):
        q = os.path.join(base, p)
        if os.path.exists(q):
            return q
    return ""


@pytest.mark.parametrize("change,cell", table_rows(), ids=[r[0] for r in table_rows()])
def test_each_row_of_where_to_change_what_names_what_its_file_defines(change, cell):
    claims = _claims(cell)
    assert claims, f"the row for {change!r} names no file"
    for p, names in claims:
        q = _path(p)
        assert q, f"{change}: {p} does not exist"
        if q.endswith(".py"):
            missing = [n for n in names if n not in _defined(q)]
            assert not missing, f"{change}: {p} does not define {', '.join(missing)}"
