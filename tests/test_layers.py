"""The package's layers import one way, share no underscore names, and draw only in reports.

The rule (docs/architecture.md): ``model -> ingest / datasets -> uncertainty -> fits ->
gap / control -> reports -> cli``, with the root helpers (``util``, ``parallel``,
``progress``) below everything. A module may import its own package and the layers below
it, never a layer above or beside it; it may not import another package's underscore
names (what is shared is made public); ``matplotlib`` is imported only in ``reports``.

The checker runs on the real tree, and on the imports that broke these rules before they
were fixed, so that it is known to catch each kind.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ftbsysid"

#: Layer rank of each top-level module or package; a module may import lower ranks only
#: (and its own package). Equal ranks of different packages are siblings: no imports.
RANK = {
    "__init__": -1, "util": -1, "parallel": -1, "progress": -1,  # root helpers
    "model": 0,
    "ingest": 1, "datasets": 1,
    "uncertainty": 2,
    "fits": 3,
    "gap": 4, "control": 4, "design": 4,
    "reports": 5,
    "cli": 6, "__main__": 6,
}

#: Only ``__version__`` may be taken from the root package by the layers.
ROOT_NAMES = {"__version__"}


@dataclass(frozen=True)
class Violation:
    module: str
    line: int
    what: str

    def __str__(self) -> str:
        return f"{self.module}:{self.line}: {self.what}"


def _module_parts(path: Path) -> tuple[str, ...]:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts
    return parts[:-1] if parts[-1] == "__init__" and len(parts) > 1 else parts


def _top(parts: tuple[str, ...]) -> str:
    return parts[1] if len(parts) > 1 else "__init__"


def _resolve(node: ast.ImportFrom, parts: tuple[str, ...], is_pkg: bool) -> str:
    if not node.level:
        return node.module or ""
    base = list(parts if is_pkg else parts[:-1])
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def check_source(source: str, module: str, is_pkg: bool = False) -> list[Violation]:
    """Violations of the layer rules by one module's source.

    Parameters
    ----------
    source : str
        Python source.
    module : str
        Its dotted name (``ftbsysid.fits.free``); it decides the layer.
    is_pkg : bool
        True for a package's ``__init__``.
    """
    parts = tuple(module.split("."))
    own = _top(parts)
    rank = RANK.get(own)
    out: list[Violation] = []
    imported_modules: dict[str, str] = {}  # local alias -> top package it came from
    for node in ast.walk(ast.parse(source)):
        targets: list[tuple[str, list[str]]] = []
        if isinstance(node, ast.Import):
            for a in node.names:
                targets.append((a.name, []))
                if a.name.startswith("ftbsysid.") and a.asname:
                    imported_modules[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(node, parts, is_pkg)
            targets.append((mod, [a.name for a in node.names]))
            for a in node.names:
                if mod.startswith("ftbsysid"):
                    imported_modules[a.asname or a.name] = f"{mod}.{a.name}"
        for mod, names in targets:
            out += _check_import(mod, names, own, rank, module, node.lineno)
    out += _check_attributes(source, own, module, imported_modules)
    return out


def _check_import(mod: str, names: list[str], own: str, rank: int | None, module: str,
                  line: int) -> list[Violation]:
    out = []
    if mod.split(".")[0] == "matplotlib" and own != "reports":
        out.append(Violation(module, line, f"imports {mod}: figures belong in ftbsysid.reports"))
    if not mod.startswith("ftbsysid"):
        return out
    mparts = mod.split(".")
    if len(mparts) == 1:  # from ftbsysid import X: X is a package or a root name
        for n in names:
            if n in ROOT_NAMES:
                continue
            out += _check_import(f"ftbsysid.{n}", [], own, rank, module, line)
        return out
    tgt = mparts[1]
    if tgt != own:
        trank = RANK.get(tgt)
        if rank is None or trank is None:
            out.append(Violation(module, line, f"imports {mod}: layer of {own!r} or {tgt!r} unknown"))
        elif trank >= rank and not (rank == trank == -1):  # the root helpers may share
            out.append(Violation(module, line, f"imports {mod}: {own} (layer {rank}) may not import "
                                               f"{tgt} (layer {trank})"))
        private = [p for p in mparts[1:] if p.startswith("_") and p != "__init__"]
        private += [n for n in names if n.startswith("_") and n not in ROOT_NAMES]
        if private:
            out.append(Violation(module, line, f"imports {mod} {names}: underscore name(s) "
                                               f"{private} of another package"))
    return out


def _check_attributes(source: str, own: str, module: str, aliases: dict[str, str]) -> list[Violation]:
    out = []
    for node in ast.walk(ast.parse(source)):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in aliases and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            src = aliases[node.value.id].split(".")
            if len(src) > 1 and src[1] != own:
                out.append(Violation(module, node.lineno, f"uses {aliases[node.value.id]}.{node.attr}: "
                                                          "an underscore name of another package"))
    return out


def check_tree(root: Path = PACKAGE) -> list[Violation]:
    out: list[Violation] = []
    for path in sorted(root.rglob("*.py")):
        parts = _module_parts(path)
        out += check_source(path.read_text(encoding="utf-8"), ".".join(parts),
                            is_pkg=path.name == "__init__.py")
    return out


def test_the_package_imports_one_way() -> None:
    violations = check_tree()
    assert not violations, "\n".join(map(str, violations))


def test_every_top_level_module_has_a_layer() -> None:
    tops = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()
            if (p.suffix == ".py") or (p.is_dir() and (p / "__init__.py").exists())}
    assert tops <= set(RANK), f"modules without a layer in RANK: {sorted(tops - set(RANK))}"


# The imports that broke the rules before they were fixed: each must be caught.
BROKEN = [
    ("ftbsysid.datasets.campaign", "from ftbsysid.control.closed_loop import synthetic_closed_loop"),
    ("ftbsysid.fits.free", "from ftbsysid.model import _kernel"),
    ("ftbsysid.control.closed_loop", "from ftbsysid.model import _kernel as _k"),
    ("ftbsysid.uncertainty.calibration", "from ftbsysid.fits.free import FreeFit"),
    ("ftbsysid.gap.refit", "from ftbsysid.fits.free import _NUISANCE_SCALE, _SCALE, _Problem"),
    ("ftbsysid.control.report", "from ftbsysid.reports.figures import _figure, png"),
    ("ftbsysid.gap.diagnose", "def f():\n    import matplotlib\n    matplotlib.use('Agg')"),
    ("ftbsysid.gap.diagnose", "import matplotlib.pyplot as plt"),
    ("ftbsysid.fits.step", "from ftbsysid.gap import diagnose"),
    ("ftbsysid.ingest.run", "from ftbsysid.datasets import make_campaign"),
    ("ftbsysid.gap.refit", "from ftbsysid.control import lqr"),
    ("ftbsysid.model.tables", "from ftbsysid import fits"),
    ("ftbsysid.gap.refit", "import ftbsysid.fits.free as ff\nx = ff._SCALE"),
]


@pytest.mark.parametrize("module,source", BROKEN, ids=[f"{m}:{s.splitlines()[-1][:40]}" for m, s in BROKEN])
def test_the_checker_catches_the_imports_that_broke_the_rules(module: str, source: str) -> None:
    assert check_source(source, module), f"not caught: {source!r} in {module}"


@pytest.mark.parametrize("module,source", [
    ("ftbsysid.fits.free", "from ftbsysid.model import kernel"),
    ("ftbsysid.fits.free.problem", "from .data import FreeRunData\nfrom ._impl import x"),
    ("ftbsysid.fits.step", "from ftbsysid import __version__"),
    ("ftbsysid.reports.control", "from ftbsysid.control.lqr import LQRResult\nimport matplotlib"),
    ("ftbsysid.cli", "from ftbsysid.reports import html"),
    ("ftbsysid.gap.diagnose", "from ftbsysid.gap._impl import x"),
])
def test_the_checker_allows_imports_down_and_within_a_package(module: str, source: str) -> None:
    assert not check_source(source, module)
