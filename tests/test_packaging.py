"""The Hydra configs ship inside the package (``torchstereo.conf``), so a wheel install runs.

``conf/`` stays at the top of the checkout; pyproject.toml installs it as the package
``torchstereo.conf`` and Hydra reads it from ``pkg://torchstereo.conf``. The slow test builds a
wheel, installs it into a fresh virtual environment and runs the ``torchstereo`` command from a
folder outside the checkout.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import zipfile
from importlib.metadata import entry_points
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from torchstereo.config import CONFIG_PATH, ConfigError, compose, conf_files

ROOT = Path(__file__).resolve().parent.parent
TINY_RUN = [
    "experiment=stereo_v_white",
    "size=8",
    "n_images=100",  # p = 2 · 8 · 8 = 128 needs >= 66 images per class
    "batch_size=50",
    "tensorboard=false",
    "progress=false",
]


def _groups() -> list[str]:
    """The config groups of the primary config's defaults list (Hydra's own, such as the
    ``override hydra/help`` entry, aside)."""
    defaults = OmegaConf.create((conf_files() / "config.yaml").read_text())["defaults"]
    keys = (key for entry in defaults if not isinstance(entry, str) for key in entry)
    return sorted(key for key in keys if not key.removeprefix("override ").startswith("hydra/"))


def _options(group: str) -> set[str]:
    files = (conf_files() / group).iterdir()
    return {f.name.removesuffix(".yaml") for f in files if f.name.endswith(".yaml")}


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib" if sys.version_info >= (3, 11) else "tomli")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without anything that would put the checkout on ``sys.path``."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(extra)
    return env


def test_packaged_config_is_found_with_importlib_resources():
    assert CONFIG_PATH == "pkg://torchstereo.conf"
    assert (conf_files() / "config.yaml").is_file()
    groups = _groups()
    assert {"background", "signal", "render", "display", "estimator", "observer"} <= set(groups)
    for group in groups:
        assert (conf_files() / group).is_dir(), group
        assert _options(group), f"config group {group} has no options"
    assert {"stereo_v_lumpy", "stereo_v_white"} <= _options("experiment")


def test_compose_works_from_another_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = compose(["experiment=stereo_v_white", "n_images=10"])
    assert cfg.background._target_ == "torchstereo.volumes.WhiteNoise"
    assert cfg.render.beta == 30.0 and cfg.n_images == 10


def test_missing_config_package_is_a_config_error(monkeypatch):
    monkeypatch.setattr("torchstereo.config.CONF_PACKAGE", "torchstereo.no_such_conf")
    with pytest.raises(ConfigError, match="not installed"):
        compose()


def test_console_script_is_declared_and_installed():
    assert _pyproject()["project"]["scripts"] == {"torchstereo": "torchstereo.__main__:cli"}
    (script,) = entry_points(group="console_scripts", name="torchstereo")
    from torchstereo.__main__ import cli

    assert script.load() is cli


def test_pyproject_ships_every_subpackage_and_config_file():
    setuptools = _pyproject()["tool"]["setuptools"]
    # every folder of Python files is a (regular or namespace) package to list
    code = {".".join(f.parent.relative_to(ROOT).parts) for f in ROOT.glob("torchstereo/**/*.py")}
    groups = {f"torchstereo.conf.{d.name}" for d in (ROOT / "conf").iterdir() if d.is_dir()}
    groups -= {"torchstereo.conf.__pycache__"}
    expected = code | {"torchstereo.conf"} | groups
    listed = set(setuptools["packages"])
    assert not expected - listed, f"add {sorted(expected - listed)} to pyproject.toml's packages"
    assert not listed - expected, f"pyproject.toml lists missing {sorted(listed - expected)}"
    assert setuptools["package-dir"] == {"torchstereo.conf": "conf"}
    shipped = {
        p
        for glob in setuptools["package-data"]["torchstereo.conf"]
        for p in (ROOT / "conf").glob(glob)
    }
    assert shipped == set((ROOT / "conf").rglob("*.yaml"))


def test_shell_completion_lists_the_experiments(tmp_path):
    # Hydra's completion protocol: the shell passes the line in COMP_LINE to `-sc query=bash`.
    done = subprocess.run(
        [sys.executable, "-m", "torchstereo", "-sc", "query=bash"],
        cwd=tmp_path,
        env=_clean_env(COMP_LINE="torchstereo experiment="),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert set(done.stdout.split()) == {f"experiment={e}" for e in _options("experiment")}


def _checkout_copy(dest: Path) -> Path:
    """The files a wheel is built from (a copy, so no stale build/ of the checkout leaks in)."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dest / name)
    for name in ("torchstereo", "conf"):
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _run(args: list, cwd: Path, env: dict[str, str]) -> str:
    done = subprocess.run(
        [str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )
    output = done.stdout + done.stderr
    assert done.returncode == 0, f"{' '.join(map(str, args))} failed:\n{output}"
    return output


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    pytest.importorskip("setuptools")
    env = _clean_env(PIP_DISABLE_PIP_VERSION_CHECK="1")
    source = _checkout_copy(tmp_path / "source")
    wheels = tmp_path / "wheels"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            wheels,
            source,
        ],
        tmp_path,
        env,
    )
    (wheel,) = wheels.glob("torchstereo-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    assert {
        f"torchstereo/conf/{p.relative_to(ROOT / 'conf').as_posix()}"
        for p in (ROOT / "conf").rglob("*.yaml")
    } <= names

    # A fresh environment that reuses torch, Hydra, … of this one but not its torchstereo:
    # plain path lines in a .pth file skip the .pth hooks (the editable install) there.
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", venv], tmp_path, env)
    bin_dir = venv / ("Scripts" if os.name == "nt" else "bin")
    python = bin_dir / ("python.exe" if os.name == "nt" else "python")
    _run(
        [
            python,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "--force-reinstall",
            "-q",
            wheel,
        ],
        tmp_path,
        env,
    )
    if sys.prefix != sys.base_prefix:  # running in a virtual environment: lend its packages
        purelib = _run(
            [python, "-I", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
            tmp_path,
            env,
        ).strip()
        Path(purelib, "_outer_environment.pth").write_text("\n".join(site.getsitepackages()))

    work = tmp_path / "work"  # outside the checkout
    work.mkdir()
    env["PATH"] = os.pathsep.join([str(bin_dir), os.environ.get("PATH", "")])
    where = _run(
        [
            python,
            "-I",
            "-c",
            "import importlib.resources as r, torchstereo; "
            "print(torchstereo.__file__); print(r.files('torchstereo.conf'))",
        ],
        work,
        env,
    ).split()
    for path in where:
        assert Path(path).resolve().is_relative_to(venv.resolve()), where

    torchstereo = bin_dir / "torchstereo"
    job = _run([torchstereo, "--cfg", "job", "experiment=stereo_v_white"], work, env)
    assert "torchstereo.volumes.WhiteNoise" in job and "beta: 30.0" in job
    helped = _run([torchstereo, "--help"], work, env)  # the packaged hydra/help template
    assert "== Experiments (experiment=NAME) ==" in helped and "stereo_v_white" in helped

    install = _run([torchstereo, "--shell-completion", "install=bash"], work, env)
    assert "complete -o nospace -o default -F hydra_bash_completion torchstereo" in install
    query = _run(
        [torchstereo, "-sc", "query=bash"], work, {**env, "COMP_LINE": "torchstereo experiment="}
    )
    experiments = {
        n.removeprefix("torchstereo/conf/experiment/").removesuffix(".yaml")
        for n in names
        if n.startswith("torchstereo/conf/experiment/")
    }
    assert set(query.split()) == {f"experiment={e}" for e in experiments}
    bash = shutil.which("bash")
    if bash is not None:  # what the shell does on <TAB> after the installed snippet
        script = (
            'eval "$(torchstereo -sc install=bash)"; COMP_LINE="torchstereo experiment=stereo_v";'
            " COMP_POINT=${#COMP_LINE}; COMP_CWORD=1; hydra_bash_completion;"
            ' printf "%s\\n" "${COMPREPLY[@]}"'
        )
        tab = _run([bash, "-c", script], work, env)
        assert set(tab.split()) == {"experiment=stereo_v_lumpy", "experiment=stereo_v_white"}

    run_dir = tmp_path / "run"
    log = _run(
        [python, "-I", "-m", "torchstereo", *TINY_RUN, f"hydra.run.dir={run_dir}"], work, env
    )
    assert "SNR =" in log
    assert (run_dir / "results.h5").is_file()
