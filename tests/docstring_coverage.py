"""Count the public definitions of a source tree that have a Google-style docstring.

    python tests/docstring_coverage.py                 # mpcil/ of this checkout
    python tests/docstring_coverage.py path/to/mpcil --missing mpcil/policies

A public definition is a module-level class or function, or a method of a public class, whose
name does not start with ``_`` (``__init__`` counts when it takes arguments). Its docstring is
Google-style when it exists and, for a function, has an ``Args:`` section if the function takes
parameters (other than ``self`` / ``cls``; an ``__init__`` may document them in the class
docstring instead) and a ``Returns:`` (or ``Yields:``) section if it returns a value. A
property or a class needs a docstring only. tests/test_habits.py uses :func:`check` on the
public API (docs/architecture.md, docs/development.md).
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Definition:
    """One public definition and what its docstring lacks (empty: Google-style)."""

    where: str  # path:line
    name: str  # dotted, from the package root
    missing: tuple[str, ...]


def _params(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> list[str]:
    a = fn.args
    names = [p.arg for p in [*a.posonlyargs, *a.args, *a.kwonlyargs]]
    names += [p.arg for p in (a.vararg, a.kwarg) if p is not None]
    return [n for n in names if n not in ("self", "cls")]


def _returns_value(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    if fn.returns is not None:
        return not (isinstance(fn.returns, ast.Constant) and fn.returns.value is None)
    own = [n for n in ast.walk(fn) if isinstance(n, ast.Return)]
    return any(r.value is not None for r in own)


def _is_property(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for d in fn.decorator_list:
        name = d.attr if isinstance(d, ast.Attribute) else getattr(d, "id", "")
        if name in ("property", "cached_property", "setter"):
            return True
    return False


def _lacks(node: ast.AST, class_doc: str | None = None, is_method: bool = False) -> tuple[str, ...]:
    doc = ast.get_docstring(node)  # type: ignore[arg-type]
    if isinstance(node, ast.ClassDef):
        return () if doc else ("docstring",)
    assert isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
    if node.name == "__init__" and class_doc and "Args:" in class_doc:
        return ()
    if not doc:
        return ("docstring",)
    if _is_property(node):
        return ()
    missing = []
    if _params(node) and "Args:" not in doc:
        missing.append("Args")
    if _returns_value(node) and node.name != "__init__":
        if "Returns:" not in doc and "Yields:" not in doc:
            missing.append("Returns")
    return tuple(missing)


def definitions(package: Path) -> list[Definition]:
    """Every public definition under ``package`` (a directory of ``.py`` files)."""
    out: list[Definition] = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package.parent)
        module = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if not isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if node.name.startswith("_"):
                continue
            out.append(Definition(f"{rel}:{node.lineno}", f"{module}.{node.name}", _lacks(node)))
            if not isinstance(node, ast.ClassDef):
                continue
            class_doc = ast.get_docstring(node)
            for item in node.body:
                if not isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                public = not item.name.startswith("_")
                if not (public or (item.name == "__init__" and _params(item))):
                    continue
                out.append(
                    Definition(
                        f"{rel}:{item.lineno}",
                        f"{module}.{node.name}.{item.name}",
                        _lacks(item, class_doc, True),
                    )
                )
    return out


def check(names: list[str], package: Path = ROOT / "mpcil") -> dict[str, tuple[str, ...]]:
    """What each of the dotted ``names`` lacks (KeyError for a name that is not defined)."""
    found = {d.name: d.missing for d in definitions(package)}
    return {n: found[n] for n in names}


def main(argv: list[str] | None = None) -> int:
    """Print ``N of M public definitions have a Google-style docstring``; exit 0."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("package", nargs="?", default=str(ROOT / "mpcil"))
    ap.add_argument("--missing", metavar="PREFIX", help="list what lacks one under PREFIX")
    args = ap.parse_args(argv)
    defs = definitions(Path(args.package))
    good = [d for d in defs if not d.missing]
    print(f"{len(good)} of {len(defs)} public definitions have a Google-style docstring")
    if args.missing:
        prefix = args.missing.replace("/", ".")
        for d in defs:
            if d.missing and d.name.startswith(prefix):
                print(f"  {d.where}  {d.name}: lacks {', '.join(d.missing)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
