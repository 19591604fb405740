"""The package's shape: imports run one way (a lower layer never imports a higher one), and
no module outside the env registry and the envs' own modules names a specific env."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "vmavc"

# lowest first; the longest matching prefix decides a module's layer
LAYERS = {
    "vmavc.errors": 0, "vmavc.version": 0, "vmavc.io": 0, "vmavc.seeding": 0, "vmavc.checkpoint": 0, "vmavc.workers": 0,
    "vmavc.run": 0,  # the run's file names
    "vmavc.envs": 1,
    "vmavc.config": 2,
    "vmavc.data": 3,
    "vmavc.models": 4,
    "vmavc.envs.dream": 5, "vmavc.train": 5,  # the dream runs a trained M
    "vmavc.agents": 6,
    "vmavc.views": 7,  # figures, the play window, the viewer page
    "vmavc.pipeline": 8, "vmavc.cli": 8,
    "vmavc": 9,  # the package's __init__
    "vmavc.lab": 10,  # comparison, ES/PGPE, model-free rows, sweeps, diagnostics, report: above the core
}
ENV_WORDS = ("cartpole", "mountaincar", "acrobot", "penetration", "frozenlake")
ENV_MODULES = ("vmavc.envs.classic", "vmavc.envs.penetration")  # the registered envs' own modules
ALLOWED = {("vmavc.config", "cartpole")}  # the default env of a run


def module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(mod: str) -> int:
    best = max((p for p in LAYERS if mod == p or mod.startswith(p + ".")), key=len)
    return LAYERS[best]


def imports(tree: ast.AST) -> set[str]:
    out = set()
    for node in ast.walk(tree):  # imports inside functions count too
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("vmavc")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("vmavc"):
            out.add(node.module)
            for a in node.names:  # `from vmavc.envs import penetration` imports a module
                sub = PKG.parent / f"{node.module}.{a.name}".replace(".", "/")
                if sub.is_dir() or sub.with_suffix(".py").exists():
                    out.add(f"{node.module}.{a.name}")
    return out


MODULES = sorted(PKG.rglob("*.py"))


def test_layer_table_covers_every_module():
    assert len(MODULES) > 30
    for p in MODULES:
        layer(module_name(p))  # raises if no prefix matches


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_no_module_imports_a_higher_layer(path):
    mod = module_name(path)
    bad = [i for i in imports(ast.parse(path.read_text())) if layer(i) > layer(mod)]
    assert not bad, f"{mod} (layer {layer(mod)}) imports higher layers: {bad}"


@pytest.mark.parametrize("path", [p for p in MODULES if not module_name(p).startswith("vmavc.lab")],
                         ids=lambda p: module_name(p))
def test_the_core_imports_nothing_from_the_lab(path):
    lab = [i for i in imports(ast.parse(path.read_text())) if i == "vmavc.lab" or i.startswith("vmavc.lab.")]
    assert not lab, f"{module_name(path)} imports the lab: {lab}"


def test_the_lab_check_catches_a_core_import_of_the_lab():
    tree = ast.parse("def f():\n    from vmavc.lab.compare import METHODS\n")
    assert "vmavc.lab.compare" in imports(tree)


def test_the_check_catches_an_upward_import():
    tree = ast.parse("def f():\n    from vmavc.agents.agent import Agent\n")
    assert any(layer(i) > layer("vmavc.data.collect") for i in imports(tree))


def _strings(tree: ast.AST):
    docs = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for stmt in body:  # docstrings and attribute docstrings: documentation, not code
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                    docs.add(id(stmt.value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.value


@pytest.mark.parametrize("path", [p for p in MODULES if not module_name(p).startswith(ENV_MODULES)],
                         ids=lambda p: module_name(p))
def test_generic_code_names_no_env(path):
    mod = module_name(path)
    named = {w for s in _strings(ast.parse(path.read_text())) for w in ENV_WORDS if w in s.lower()}
    assert named <= {w for m, w in ALLOWED if m == mod}, f"{mod} names envs {sorted(named)}: ask the env's spec"


def test_the_env_name_check_catches_a_branch():
    tree = ast.parse('"""docs may say cartpole"""\nif env == "penetration":\n    pass\n')
    assert list(_strings(tree)) == ["penetration"]
