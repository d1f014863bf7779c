"""The package layout of docs/architecture.md, checked on the code: no import circles, imports only downwards."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "fourierpc"

# package -> packages it must never import (docs/architecture.md, "may import")
FORBIDDEN = {
    "fourierpc.types": [
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.policy",
    ],
    "fourierpc.frames": [
        "fourierpc.features",
        "fourierpc.geometry",
        "fourierpc.encoders",
        "fourierpc.diffusion",
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.policy",
    ],
    "fourierpc.features": [
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.policy",
    ],
    "fourierpc.geometry": [
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.policy",
    ],
    "fourierpc.encoders": [
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.policy",
    ],
    "fourierpc.diffusion": [
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.policy",
    ],
    "fourierpc.policy": [
        "fourierpc.data",
        "fourierpc.sim",
        "fourierpc.integrations",
        "fourierpc.cli",
        "fourierpc.callbacks",
    ],
    "fourierpc.data": ["fourierpc.sim", "fourierpc.integrations", "fourierpc.cli", "fourierpc.callbacks"],
    "fourierpc.sim": ["fourierpc.data", "fourierpc.integrations", "fourierpc.cli", "fourierpc.callbacks"],
    "fourierpc.analysis": ["fourierpc.data", "fourierpc.integrations", "fourierpc.cli", "fourierpc.callbacks"],
    "fourierpc.callbacks": ["fourierpc.data", "fourierpc.integrations", "fourierpc.cli"],
    "fourierpc.integrations": ["fourierpc.cli", "fourierpc.callbacks"],
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in ROOT.rglob("*.py")}


def _resolve(name: str, node: ast.ImportFrom | ast.Import, is_package: bool, modules: set[str]) -> set[str]:
    if isinstance(node, ast.ImportFrom):
        if node.level:
            base = name.split(".") if is_package else name.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            target = ".".join([*base, node.module] if node.module else base)
        else:
            target = node.module or ""
        candidates = [target] + [f"{target}.{a.name}" for a in node.names]
    else:
        candidates = [a.name for a in node.names]
    found = set()
    for c in candidates:
        while c and c not in modules:
            c = c.rpartition(".")[0]
        if c:
            found.add(c)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> fourierpc modules it imports (anywhere in the file, function-level imports included)."""
    modules = _modules()
    names = set(modules)
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                deps |= _resolve(name, node, path.name == "__init__.py", names)
        deps.discard(name)
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package(module: str, depth: int = 2) -> str:
    return ".".join(module.split(".")[:depth])


def test_no_import_circles_between_modules() -> None:
    assert _cycles(import_graph()) == []


def test_no_import_circles_between_packages() -> None:
    graph = import_graph()
    packages: dict[str, set[str]] = {}
    for a, deps in graph.items():
        for b in deps:
            if _package(a) != _package(b):
                packages.setdefault(_package(a), set()).add(_package(b))
    assert _cycles(packages) == []


def test_imports_flow_downwards() -> None:
    bad = []
    for module, deps in import_graph().items():
        for pkg, forbidden in FORBIDDEN.items():
            if module == pkg or module.startswith(pkg + "."):
                bad += [f"{module} -> {d}" for d in deps if any(d == f or d.startswith(f + ".") for f in forbidden)]
    assert bad == []


def test_integrations_do_not_import_each_other() -> None:
    bad = []
    for module, deps in import_graph().items():
        if not module.startswith("fourierpc.integrations."):
            continue
        own = _package(module, 3)
        allowed = {own} | ({"fourierpc.integrations.robosuite"} if own == "fourierpc.integrations.robocasa" else set())
        bad += [
            f"{module} -> {d}"
            for d in deps
            if d.startswith("fourierpc.integrations.") and _package(d, 3) not in allowed
        ]
    assert bad == []


def test_the_graph_sees_a_circle_when_there_is_one(tmp_path: Path) -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_is_much_over_500_lines() -> None:
    long = {n: len(p.read_text(encoding="utf-8").splitlines()) for n, p in _modules().items()}
    assert {n: k for n, k in long.items() if k > 550} == {}


OLD_CHECKPOINT = Path(__file__).parent / "data" / "precision_tiny_v0.ckpt"
"""Written by ``fourierpc fit --config precision.yaml`` (2 steps, a tiny model) before the packages moved."""


def test_checkpoint_of_the_old_layout_loads_and_rolls_out(tmp_path: Path) -> None:
    import json

    import torch

    from fourierpc.cli import main
    from fourierpc.policy import Policy, load

    data = torch.load(OLD_CHECKPOINT, map_location="cpu", weights_only=False)
    assert data["hyper_parameters"]["_class_path"] == "fourierpc.policy.DiffusionPolicy"
    assert data["PrecisionDataModule"]["eval_env"]["name"] == "precision"  # the datamodule of the old layout
    policy = load(str(OLD_CHECKPOINT))
    assert isinstance(policy, Policy)
    # its proprioception indices (ego_frame, ego_yaw) became the frame component, its flat EDM keys the EDM's
    frame = policy.reference_frame
    assert type(frame).__name__ == "EndEffectorFrame" and (frame.rotation, frame.action_dims) == ("yaw", [0, 1])
    assert policy.edm.noise_distribution == "lognormal"
    out = tmp_path / "rollout.json"
    code = main(
        ["rollout", "--ckpt", str(OLD_CHECKPOINT), "--env", "precision", "--episodes", "1", "--max-steps", "3",
         "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert code in (0, None)
    result = json.loads(out.read_text())
    assert len(result["episodes"]) == 1 and result["episodes"][0]["length"] == 3


def test_real_preprocess_defaults_match_the_datamodule_signature() -> None:
    import inspect

    from fourierpc.integrations.real import RealRobotDataModule
    from fourierpc.integrations.real.preprocess import PREPROCESS_DEFAULTS

    params = inspect.signature(RealRobotDataModule.__init__).parameters
    assert {k: params[k].default for k in PREPROCESS_DEFAULTS} == PREPROCESS_DEFAULTS


def test_policy_core_is_generic() -> None:
    """The policy knows no task: at most 24 arguments, no proprioception indices or rotations in its module."""
    import inspect

    from fourierpc.policy import Policy

    assert len(inspect.signature(Policy.__init__).parameters) - 1 <= 24
    text = (Path(__file__).parents[1] / "fourierpc" / "policy" / "core.py").read_text()
    for word in ("ego", "yaw", "cos", "sin(", "rotate", "quaternion"):
        assert word not in text, f"policy/core.py mentions {word!r}: task-specific frames belong in fourierpc.frames"
