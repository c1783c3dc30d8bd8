"""The import structure: ``vobench`` does not depend on ``baselines`` (except through the method
registry), and no two modules import each other, directly or around a longer loop.

Imports are read with :mod:`ast` from the source (every ``import`` statement, also those inside
functions: a lazy import still makes the two modules depend on each other), so the test needs
nothing importable and fails on the line that adds a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vobench", "baselines")
#: the vobench modules allowed to name baselines: the registry and its built-in method classes
#: (which import their baseline lazily, when a method first runs)
REGISTRY = ("vobench.methods", "vobench.builtin_methods")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict:
    """``{module name: path}`` of every module of the packages."""
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(name: str, path: Path, known: dict) -> list:
    """``[(imported module, line)]`` of one module, resolved to modules of the packages."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out = []
    # a module-level __getattr__ holds lazy aliases of names that moved elsewhere (old import paths
    # kept working): resolved only when the old name is used, so not a dependency of the code
    shims = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "__getattr__"]
    skip = {id(x) for shim in shims for x in ast.walk(shim)}
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            # "from pkg import sub" imports the submodule pkg.sub when there is one
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # "import vobench.x.y" where y is a name: the module x
                t = t.rpartition(".")[0]
            if t and t != name:
                out.append((t, node.lineno))
    return out


def _graph() -> dict:
    known = _modules()
    return {name: _imports(name, path, known) for name, path in known.items()}


def test_import_parser_resolves_a_known_dependency():
    """The parser itself: the EKF's filter imports its config, vobench's consistency its geometry."""
    graph = _graph()
    assert "baselines.ekf.config" in {t for t, _ in graph["baselines.ekf.filter"]}
    assert "vobench.geometry" in {t for t, _ in graph["vobench.consistency"]}


def test_vobench_does_not_import_baselines_except_the_registry():
    offending = [f"{name} line {line} imports {target}"
                 for name, edges in _graph().items() if name.startswith("vobench") and name not in REGISTRY
                 for target, line in edges if target.split(".")[0] == "baselines"]
    assert not offending, "vobench must not depend on baselines:\n" + "\n".join(offending)


def _cycles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, out, counter = {}, {}, set(), [], [], [0]
    edges = {n: sorted({t for t, _ in e}) for n, e in graph.items()}
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(edges[root]))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter[0]
                    counter[0] += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(edges[nxt])))
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        m = stack.pop()
                        on_stack.discard(m)
                        comp.append(m)
                        if m == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"a": [("b", 1)], "b": [("c", 1)], "c": [("a", 1), ("d", 1)], "d": []}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_import_cycle():
    graph = _graph()
    # a package's __init__ importing its own submodules (re-exports) is not a dependency loop of
    # the code: drop the edges from a package to the modules inside it
    pruned = {n: [(t, line) for t, line in e if not t.startswith(n + ".")] for n, e in graph.items()}
    cycles = _cycles(pruned)
    detail = ["  " + " <-> ".join(c) for c in cycles]
    assert not cycles, "import cycles:\n" + "\n".join(detail)


#: every public module-level name of the modules split by issue 19, as they were before the split:
#: code written against the old paths keeps working (the packages and facades re-export them)
OLD_PUBLIC_NAMES = {
    "baselines.ekf": "CORRELATION_MODELS CORRELATION_OPTIONS CameraMeasurements EkfConfig FusedResult "
                     "ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE ROBOT_LOCALIZATION_PROCESS_NOISE STATE_MODELS TuneResult "
                     "TuneSpec consistency_frame estimate_camera_correlation evaluate_config fit fuse load_config "
                     "mcfusion_measurements nees nees_bounds relative_pose_cov_to_twist_cov relative_pose_to_twist "
                     "relative_pose_to_twist_jacobian relative_poses_to_twists rpe_per_frame run_sequence save_outputs "
                     "simulate_stream summarise_consistency tune tune_on_sequences twist_cov_to_relative_pose_cov "
                     "twist_to_relative_pose",
    "baselines.orb": "KltOrbTracker MonoVO OrbConfig TwoViewResult camera_to_vehicle run_sequence track_frames "
                     "two_view_geometry",
    "vobench.evaluate": "AlignmentInfo DeltaUnit EvaluationResult KITTI_LENGTHS METRICS PoseRelation STATISTICS ape "
                        "evaluate kitti_odometry pair_indices relative_errors rpe statistics",
    "vobench.synth.render": "CHANNELS CameraModel FIRE_OFFSETS_US SurfaceHits box_pulse camera_rig fbm radiance "
                            "shadow_map trace",
    "vobench.mcfusion.model": "CameraArm FusionModule McFusionNet McFusionOutput McFusionStream build_encoder "
                              "fusion_loss window_lengths xavier_init zero_missing",
    "vobench.mcfusion.inference": "METHOD McFusionPrediction RUNTIME_FIELDS load_model own_clock_labels predict "
                                  "run_sequence sequence_clocks",
}


def test_names_of_the_split_modules_stay_importable_from_their_old_paths():
    import importlib

    missing = [f"{mod}.{name}" for mod, names in OLD_PUBLIC_NAMES.items()
               for name in names.split() if not hasattr(importlib.import_module(mod), name)]
    assert not missing, "no longer importable: " + ", ".join(missing)
