"""Installs are reproducible: the environment the suite runs in is the one ``requirements.lock`` pins,
and the npm side is pinned by a committed package.json and its lock (``bash .ci/lock`` refreshes
both; ``bash .ci/run --latest`` deselects the first test and reports the drift instead)."""

from __future__ import annotations

import json
import re
from importlib import metadata

from conftest import REPO

#: Installer tools that a venv brings itself and the lock leaves out (``pip freeze`` omits them).
TOOLS = {"pip", "setuptools", "wheel", "polysim"}


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _locked() -> dict[str, str]:
    pins = {}
    for line in (REPO / "requirements.lock").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep and version, f"requirements.lock: not an exact pin: {line!r}"
            pins[_canonical(name)] = version
    return pins


def test_installed_packages_are_the_locked_ones():
    locked = _locked()
    installed = {_canonical(d.metadata["Name"]): d.version for d in metadata.distributions()}
    unlocked = sorted(set(installed) - set(locked) - TOOLS)
    assert not unlocked, f"installed but not in requirements.lock (run bash .ci/lock): {unlocked}"
    wrong = {n: (v, installed[n]) for n, v in locked.items() if installed.get(n) != v}
    assert not wrong, f"locked vs installed versions differ: {wrong}"


def test_every_declared_dependency_is_locked():
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = project["dependencies"] + [d for extra in project["optional-dependencies"].values() for d in extra]
    names = {_canonical(re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0]) for d in declared}
    assert names <= set(_locked()), sorted(names - set(_locked()))


def test_gltf_validator_is_pinned_exactly_in_package_json_and_its_lock():
    package = json.loads((REPO / ".ci" / "node" / "package.json").read_text())
    lock = json.loads((REPO / ".ci" / "node" / "package-lock.json").read_text())
    wanted = package["dependencies"]["gltf-validator"]
    assert re.fullmatch(r"\d+\.\d+\.\d+[-.\w]*", wanted), f"not an exact version: {wanted}"
    assert lock["packages"]["node_modules/gltf-validator"]["version"] == wanted
