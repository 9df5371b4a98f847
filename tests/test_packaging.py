"""The package's metadata as a user meets it: the dependency bounds in pyproject.toml against the versions
installed here (read by importlib.metadata, not by the code under test), and ``hwdisplay --version``."""

from __future__ import annotations

import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
from packaging.requirements import Requirement  # matplotlib's own dependency, so always installed with it

from hwdisplay.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
REQUIREMENTS = [Requirement(text) for text in PROJECT["dependencies"]]


@pytest.mark.parametrize("requirement", REQUIREMENTS, ids=[r.name for r in REQUIREMENTS])
def test_every_dependency_is_bounded_both_ways_and_the_installed_one_is_within(requirement):
    operators = {spec.operator for spec in requirement.specifier}
    assert operators == {">=", "<"}, f"{requirement}: a lower (>=) and an upper (<) bound, as the rule says"
    installed = version(requirement.name)
    assert requirement.specifier.contains(installed, prereleases=True), \
        f"{requirement.name} {installed} is installed, outside {requirement.specifier}"


def test_openexr_releases_without_the_stream_api_are_excluded():
    """3.2.4 has no ``OpenEXR.File``; 3.3.0 and 3.4.0 raise ``TypeError`` on the stream objects the EXR
    reader and writer pass; 3.5.0 is the first that works (issue 22)."""
    [exr] = [r for r in REQUIREMENTS if r.name == "OpenEXR"]
    assert [exr.specifier.contains(v) for v in ("3.2.4", "3.3.0", "3.4.0", "3.5.0")] == [False, False, False, True]


def test_version_prints_the_package_version_and_exits_0(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"hwdisplay {PROJECT['version']}\n"


def test_every_package_folder_is_listed_under_its_own_import_name():
    """``pyproject.toml`` lists each folder with an ``__init__.py``; drivers/ and shaders/ go in as
    ``hwdisplay.drivers`` and ``hwdisplay.shaders``, so the install claims no global import name but ``hwdisplay``."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapped = {folder: name for name, folder in config["package-dir"].items()}
    folders = sorted(p.parent.relative_to(ROOT) for top in ("hwdisplay", "drivers", "shaders")
                     for p in (ROOT / top).rglob("__init__.py"))
    names = {mapped.get(str(f.parts[0]), f.parts[0]) + "".join(f".{part}" for part in f.parts[1:]) for f in folders}
    assert names == set(config["packages"])
    assert all(name == "hwdisplay" or name.startswith("hwdisplay.") for name in names)
