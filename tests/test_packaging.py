"""One import name: the folders labeler/, estimator/, cli/ and calibration_data/ are installed as
armsight.labeler, armsight.estimator, armsight.cli and armsight.calibration_data (pyproject.toml's
package-dir), nothing else. Checked here: the layering of the sources (labeler imports neither estimator
nor cli, estimator no cli, no import cycle), that the old top-level names are gone from an installed
environment, and that a built wheel holds every module and data file and runs on its own."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("labeler", "estimator", "cli", "calibration_data")
# which armsight packages each package may import (itself always)
ALLOWED = {"labeler": {"calibration_data"}, "estimator": {"labeler", "calibration_data"},
           "cli": {"labeler", "estimator", "calibration_data"}, "calibration_data": set()}


def source_modules() -> dict[str, Path]:
    """armsight module name -> source file, for every .py file of the four folders."""
    mods = {}
    for folder in FOLDERS:
        for path in sorted((REPO / folder).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(("armsight",) + parts)] = path
    return mods


def imports_of(name: str, path: Path, modules: set[str], top_level_only: bool = False) -> set[str]:
    """Absolute names of the modules ``path`` (module ``name``) imports, relative imports resolved. With
    ``top_level_only``, only imports run when the module is imported (not those inside functions)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    nodes = []

    def walk(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                nodes.append(child)
            elif not (top_level_only and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))):
                walk(child)

    walk(tree)
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
            continue
        if node.level:
            base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module
        found.add(target)
        found.update(f"{target}.{alias.name}" for alias in node.names if f"{target}.{alias.name}" in modules)
    return found


def test_sources_use_one_import_name_and_keep_their_layers():
    modules = source_modules()
    problems = []
    for name, path in modules.items():
        own = name.split(".")[1]
        for target in imports_of(name, path, set(modules)):
            top = target.split(".")[0]
            if top in FOLDERS:
                problems.append(f"{path.relative_to(REPO)}: imports '{target}' (the old top-level name)")
            elif top == "armsight":
                other = target.split(".")[1] if "." in target else None
                if other != own and other not in ALLOWED[own]:
                    problems.append(f"{path.relative_to(REPO)}: {own} imports {target}")
    assert not problems, "\n".join(problems)


def test_tests_and_benchmarks_use_the_armsight_names():
    """Run from the repo root, the old names would still import (the folders are on sys.path there): as a
    second copy of every module. Nothing may use them."""
    problems = []
    for path in sorted(p for d in ("tests", "benchmarks", "scripts") for p in (REPO / d).rglob("*.py")):
        for target in imports_of(path.stem, path, set()):
            if target.split(".")[0] in FOLDERS:
                problems.append(f"{path.relative_to(REPO)}: imports '{target}'")
    assert not problems, "\n".join(problems)


def test_nothing_but_the_tests_imports_the_cli():
    """The CLI parses, calls the packages and prints: the workflows it runs live in estimator/workflows, so
    benchmarks and scripts (and the packages: test above) use them without the CLI, inside functions too."""
    problems = []
    for path in sorted(p for d in ("benchmarks", "scripts") for p in (REPO / d).rglob("*.py")):
        for target in imports_of(path.stem, path, set()):
            if target == "armsight.cli" or target.startswith("armsight.cli."):
                problems.append(f"{path.relative_to(REPO)}: imports '{target}'")
    assert not problems, "\n".join(problems)


def test_no_import_cycle_between_modules():
    """Module-level imports form no cycle (in particular workflows/demo.py <-> workflows/experiment.py)."""
    modules = source_modules()
    graph = {name: {t for t in imports_of(name, path, set(modules), top_level_only=True)
                    if t in modules and t != name}
             for name, path in modules.items()}
    # the graph sees relative imports: demo and experiment share workflows/orchestration.py, neither imports the other
    assert "armsight.estimator.workflows.orchestration" in graph["armsight.estimator.workflows.demo"]
    assert "armsight.estimator.workflows.orchestration" in graph["armsight.estimator.workflows.experiment"]
    assert "armsight.estimator.workflows.experiment" not in graph["armsight.estimator.workflows.demo"]
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "\n".join(cycles)


def test_pyproject_lists_every_folder_under_its_armsight_name():
    """Packages are listed by hand (setuptools' find does not rename): a new sub-folder must be added."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())
    tool = config["tool"]["setuptools"]
    assert tool["package-dir"] == {f"armsight.{f}": f for f in FOLDERS}
    want = {".".join(("armsight",) + d.relative_to(REPO).parts)
            for f in FOLDERS for d in [REPO / f, *(REPO / f).rglob("*")]
            if d.is_dir() and d.name != "__pycache__" and any(p.is_file() for p in d.iterdir())}
    assert set(tool["packages"]) == want
    assert config["project"]["scripts"]["armsight"] == "armsight.cli.main:main"


def neutral_env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    return {**env, **extra}


def run_python(code: str, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=neutral_env(**env), capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("old", FOLDERS)
def test_old_top_level_names_are_not_importable(old, tmp_path):
    proc = run_python(f"import {old}", tmp_path)
    assert proc.returncode != 0 and f"ModuleNotFoundError: No module named '{old}'" in proc.stderr, proc.stderr


def test_installed_names_import_and_the_script_runs_from_a_neutral_folder(tmp_path):
    proc = run_python("import armsight.labeler, armsight.estimator, armsight.cli, armsight.calibration_data",
                      tmp_path)
    assert proc.returncode == 0, proc.stderr
    script = Path(sys.executable).with_name("armsight")
    assert script.is_file(), f"no armsight script beside {sys.executable} (pip install -e .)"
    proc = subprocess.run([str(script), "--help"], cwd=tmp_path, env=neutral_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0 and "simulate" in proc.stdout and "robots" in proc.stdout, proc.stderr


WHEEL_CHECK = """
import json, sys
from importlib import resources
from pathlib import Path
import armsight.cli, armsight.calibration_data
from armsight.estimator.workflows.shipped_model import BASE_MODEL
from armsight.labeler.camera import preset
from armsight.labeler.calibration.targets import shipped_spec
shader = resources.files("armsight.labeler") / "shaders" / "fast_mesh.frag"
print(json.dumps({"cli": armsight.cli.__file__, "data": str(resources.files("armsight.calibration_data")),
                  "base_model": str(BASE_MODEL), "base_model_exists": BASE_MODEL.is_file(),
                  "shader": str(shader), "shader_exists": shader.is_file(),
                  "kinect_width": preset("kinect_v2").width, "charuco": shipped_spec("charuco").kind}))
"""


@pytest.mark.slow
def test_a_built_wheel_holds_every_module_and_data_file_and_runs(tmp_path):
    """Build a wheel from a copy of the sources (nothing written into the repo), install it with
    ``pip --target`` (its dependencies are this environment's) and run it from a neutral folder: the
    wheel's own code and package data are used, not the editable install's folders."""
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for f in FOLDERS:
        shutil.copytree(REPO / f, src / f, ignore=ignore)
    for f in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / f, src / f)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "wheel")],
                   check=True, cwd=tmp_path, env=neutral_env(), capture_output=True, timeout=600)
    [wheel] = (tmp_path / "wheel").glob("armsight-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    want = {"armsight/" + p.relative_to(REPO).as_posix() for f in FOLDERS for p in (REPO / f).rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and not p.name.endswith(".pyc")}
    assert want <= names, sorted(want - names)
    assert not [n for n in names if not n.startswith(("armsight/", "armsight-"))]
    assert "armsight/__init__.py" not in names   # armsight is a namespace package

    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)],
                   check=True, cwd=tmp_path, env=neutral_env(), capture_output=True, timeout=600)
    neutral = tmp_path / "neutral"
    neutral.mkdir()
    proc = run_python(WHEEL_CHECK, neutral, PYTHONPATH=str(site))
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("cli", "data", "base_model", "shader"):
        assert Path(got[key]).resolve().is_relative_to(site.resolve()), (key, got[key])
    assert got["base_model_exists"] and got["shader_exists"], got
    assert got["kinect_width"] == 512 and got["charuco"] == "charuco"

    for args in (["--help"], ["robots"]):
        proc = subprocess.run([sys.executable, "-m", "armsight.cli", *args], cwd=neutral,
                              env=neutral_env(PYTHONPATH=str(site)), capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
    assert "ur5" in proc.stdout and "iiwa" in proc.stdout


def test_the_ray_extra_is_pinned_locked_and_installed_by_setup():
    """armsight[ray] pins ray as the direct dependencies are pinned; requirements-ray.lock pins what it adds to
    requirements.lock (every requirement of the installed ray is in one of the two), and scripts/setup.sh
    installs it, its stamp hashing the lock, so that CI runs the Ray engine's tests."""
    import re
    from importlib.metadata import requires, version

    def pins(path: Path) -> dict[str, str]:
        found = {}
        for line in path.read_text().splitlines():
            line = line.split("#")[0].strip()
            if line:
                name, _, pinned = line.partition("==")
                found[re.sub(r"[-_.]+", "-", name).lower()] = pinned
        return found

    extra = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["ray"]
    ray_lock, lock = pins(REPO / "requirements-ray.lock"), pins(REPO / "requirements.lock")
    assert extra == [f"ray=={ray_lock['ray']}"] and version("ray") == ray_lock["ray"]
    assert not set(ray_lock) & set(lock)
    for req in requires("ray") or []:
        if "extra ==" in req:
            continue
        name = re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9._-]+", req).group()).lower()
        assert name in ray_lock or name in lock, req
        assert version(name) == (ray_lock | lock)[name], name
    setup = (REPO / "scripts" / "setup.sh").read_text()
    assert "install -r requirements-ray.lock" in setup
    assert re.search(r"want=.*cat [^|]*requirements-ray\.lock", setup)
