"""pyproject.toml: dependencies cover requirements.txt's pins; every program has a console script
whose target imports and has ``main``; --help prints each program's description once."""

from __future__ import annotations

import importlib
import re
import subprocess
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parent.parent
PYTHON = REPO / ".venv" / "bin" / "python"
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
PROGRAMS = sorted(p.stem for p in (REPO / "programs").glob("*.py") if p.stem != "__init__")


def _pins() -> dict[str, str]:
    pins = {}
    for line in (REPO / "requirements.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.lower()] = version
    return pins


def _reqs(specs) -> dict[str, Requirement]:
    return {Requirement(s).name.lower(): Requirement(s) for s in specs}


def test_dependencies_admit_the_pinned_versions():
    deps = _reqs(PROJECT["dependencies"])
    extras = {name: _reqs(specs) for name, specs in PROJECT["optional-dependencies"].items()}
    for name, version in _pins().items():
        where = "test" if name in ("pytest", "hypothesis") else "ray" if name == "ray" else None
        req = (extras[where] if where else deps).get(name)
        assert req is not None, f"{name} missing from {'[' + where + ']' if where else 'dependencies'}"
        assert req.specifier.contains(version), f"{req} excludes the pinned {name}=={version}"
    assert "ray" not in deps and "pytest" not in deps and "hypothesis" not in deps


def test_every_program_has_a_console_script_that_imports():
    scripts = PROJECT["scripts"]
    targets = {value.split(":")[0] for value in scripts.values()}
    assert targets == {f"programs.{p}" for p in PROGRAMS}
    for name, value in scripts.items():
        assert re.fullmatch(r"prox-[a-z-]+", name)
        module, func = value.split(":")
        assert callable(getattr(importlib.import_module(module), func)), value


@pytest.mark.parametrize("program", ["fit", "fit_batch", "evaluate"])
def test_help_prints_the_description_once(program):
    out = subprocess.run([str(PYTHON), str(REPO / "programs" / f"{program}.py"), "--help"], capture_output=True,
                         text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    doc = (importlib.import_module("prox_drake.batch.cli").DESCRIPTION if program == "fit_batch"
           else importlib.import_module(f"programs.{program}").__doc__)
    first = doc.strip().splitlines()[0][:50]
    assert out.stdout.count(first) == 1, out.stdout
