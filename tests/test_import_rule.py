"""The processes share only messages/ (and common/): flight, sim, ground and bridge never import each other."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROCESS_PACKAGES = ("flight", "sim", "ground", "bridge", "recorder")
# Pure cores must not touch transport or telemetry.
CORE_FORBIDDEN = ("zenoh", "pymavlink", "rerun")


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", PROCESS_PACKAGES)
def test_process_packages_do_not_import_each_other(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no Python files"
    others = set(PROCESS_PACKAGES) - {package}
    offenders = {str(f.relative_to(ROOT)): sorted(imported_top_levels(f) & others) for f in files}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"{package}/ imports another process package: {offenders}"


@pytest.mark.parametrize("package", ("common", "messages"))
def test_shared_packages_import_no_process_package(package):
    for f in sorted((ROOT / package).rglob("*.py")):
        bad = imported_top_levels(f) & set(PROCESS_PACKAGES)
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def test_common_imports_no_transport():
    for f in sorted((ROOT / "common").rglob("*.py")):
        bad = imported_top_levels(f) & set(CORE_FORBIDDEN)
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"
