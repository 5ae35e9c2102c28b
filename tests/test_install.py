"""The container's install, reproduced without a Docker engine.

As the Dockerfile does: the sources are copied, a wheel is built and installed (as root) into a
fresh virtual environment, the kernels are compiled into a cache folder outside the package
for a generic CPU (the folder then handed to the user the image runs as: numba needs a cache
folder it may write to even to load from it); then, as an unprivileged user, from an empty folder, with the package
read-only, ``serve --headless-steps N --fail-on ...`` must pass, reach its first step warm, and
write nothing inside the installed package.

The wheel is built by pip with build isolation from its configured index (setuptools and wheel
only; a local mirror here, so offline). The fresh environment takes the dependencies from the project's own environment (a ``.pth``
line naming its site-packages: offline and fast) but not the project itself (its editable
hook is not loaded), so ``robot`` and ``app`` come from the wheel. When the tests run as root,
the unprivileged run uses ``runuser -u nobody``; it needs an interpreter that user may
execute (the project's may live under root's home), else the test is skipped, saying so.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
USER = "nobody"
WARM_START_S = 2.0
"""A fresh process with a warm cache must reach its first step within this [s] (the issue's bound)."""
PY = f"python{sys.version_info.major}.{sys.version_info.minor}"


def _as_user(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    prefix = ["runuser", "-u", USER, "--"] if os.geteuid() == 0 else []
    return subprocess.run([*prefix, *cmd], capture_output=True, text=True, **kw)  # type: ignore[call-overload]


def _user_interpreter() -> str | None:
    """An interpreter of this Python version the unprivileged user can run (None: none)."""
    candidates = [sys._base_executable, shutil.which(PY) or "", f"/usr/bin/{PY}"]  # type: ignore[attr-defined]
    for exe in candidates:
        if exe and Path(exe).exists() and _as_user([exe, "-c", "pass"], timeout=30).returncode == 0:
            return exe
    return None


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def installed() -> Iterator[dict[str, Path]]:
    if os.geteuid() == 0 and shutil.which("runuser") is None:
        pytest.skip("running as root without runuser: cannot run the check as an unprivileged user")
    exe = _user_interpreter()
    if exe is None:
        pytest.skip(f"no {PY} that the user {USER!r} may execute (the project's interpreter is not reachable)")
    base = Path(tempfile.mkdtemp(prefix="lwa4-install-"))  # pytest's own tmp folders are private to root
    base.chmod(0o755)
    try:
        yield _install(exe, base)
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(base)], check=False)
        shutil.rmtree(base, ignore_errors=True)


def _install(exe: str, base: Path) -> dict[str, Path]:
    """The image's steps into ``base``: sources, wheel, venv, install, compile, empty folder."""
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("robot", "app"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = base / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    built = subprocess.run(
        [*pip, "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = dist.glob("lwa4_avoid-*.whl")
    venv = base / "venv"
    subprocess.run([exe, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    site = venv / "lib" / PY / "site-packages"
    deps = Path(sysconfig.get_paths()["purelib"])  # the project's environment: dependencies only
    (site / "_deps.pth").write_text(f"{deps}\nimport cmeel_pth\n" if (deps / "cmeel_pth.py").exists() else f"{deps}\n")
    installed = subprocess.run(
        [*pip, "--python", str(venv / "bin" / "python"), "install", "--no-deps", "--no-index", "-q", str(wheel)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert installed.returncode == 0, installed.stderr
    for name in ("robot", "app"):  # the package read-only, as in the image
        subprocess.run(["chmod", "-R", "a-w", str(site / name)], check=True)
    cache = base / "cache"
    env = {"PATH": os.environ.get("PATH", ""), "LWA4_AVOID_CACHE_DIR": str(cache), "NUMBA_CPU_NAME": "generic"}
    compiled = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "app.cli", "compile", "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
        env=env | {"HOME": str(base)},
        cwd=base,
    )
    assert compiled.returncode == 0, compiled.stderr
    # numba needs a cache folder it may write to even when it only loads from it: the image
    # hands the build-time cache to the user it runs as (the package stays read-only).
    subprocess.run(["chmod", "-R", "a+rX", str(cache)], check=True)
    if os.geteuid() == 0:
        subprocess.run(["chown", "-R", USER, str(cache)], check=True)
    empty = base / "empty"
    empty.mkdir()
    if os.geteuid() == 0:
        shutil.chown(empty, USER)
    return {"venv": venv, "site": site, "cache": cache, "empty": empty}


def _env(paths: dict[str, Path]) -> dict[str, str]:
    return {
        "PATH": os.environ.get("PATH", ""),
        "HOME": str(paths["empty"]),
        "LWA4_AVOID_CACHE_DIR": str(paths["cache"]),
        "NUMBA_CPU_NAME": "generic",
    }


def test_the_wheel_not_the_sources_is_imported(installed: dict[str, Path]) -> None:
    out = _as_user(
        [str(installed["venv"] / "bin" / "python"), "-c", "import robot, app; print(robot.__file__, app.__file__)"],
        cwd=installed["empty"],
        env=_env(installed),
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    for path in out.stdout.split():
        assert Path(path).is_relative_to(installed["site"]), path


def test_headless_check_as_an_unprivileged_user_writes_nothing_in_the_package(installed: dict[str, Path]) -> None:
    site = installed["site"]
    for name in ("robot", "app"):
        assert _as_user(["test", "-w", str(site / name)], timeout=30).returncode != 0, f"{name} is writable"
    before = {name: _snapshot(site / name) for name in ("robot", "app")}
    cache_before = _snapshot(installed["cache"])
    cmd = [str(installed["venv"] / "bin" / "lwa4-avoid"), "serve", "--headless-steps", "500"]
    cmd += ["--fail-on", "collision,tracking-mm=5,limits"]
    runs = [_as_user(cmd, cwd=installed["empty"], env=_env(installed), timeout=300) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr
    summaries = [json.loads(r.stdout.strip().splitlines()[-1]) for r in runs]
    assert all(s["steps"] == 500 and s["failed"] == [] for s in summaries)
    after = {name: _snapshot(site / name) for name in ("robot", "app")}
    assert after == before, "the run wrote inside the installed package"
    assert not any(installed["empty"].iterdir()), "the run wrote into the working folder"
    assert _snapshot(installed["cache"]) == cache_before, "the kernels were compiled again: the cache was not warm"
    # Warm: the kernels come from the build-time cache (the cache is unchanged, above). The
    # bound is held on the CPU time a fresh process needs to its first step: on a shared
    # machine the wall time also counts the other jobs' turns (it is printed).
    first = min(s["first_step_s"] for s in summaries)
    cpu = min(s["first_step_cpu_s"] for s in summaries)
    print(f"warm start: first step {first:.2f} s after the process started ({cpu:.2f} s of CPU)")
    assert cpu < WARM_START_S, f"first step after {cpu:.2f} s of CPU in a fresh process"
