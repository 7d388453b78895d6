"""Cheap checks of scripts/install.sh, .ci/run and the Dockerfile (no network, no installs).

CI proves the install itself by running the script; these tests pin the contract between the
three files (the Dockerfile must use the script, CI must run the README's test command).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "scripts" / "install.sh"
CI = REPO / ".ci" / "run"
DOCKERFILE = REPO / "Dockerfile"

BASE_PACKAGES = ("coinor-libipopt-dev", "liblapack-dev", "libblas-dev", "pkg-config")


def _sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", *args], capture_output=True, text=True, timeout=60, cwd=REPO, check=False
    )


def test_scripts_parse():
    for script in (INSTALL, CI):
        r = _sh("-n", str(script))
        assert r.returncode == 0, r.stderr
        assert "set -euo pipefail" in script.read_text(), script


def test_install_usage_errors():
    r = _sh(str(INSTALL), "--help")
    assert r.returncode == 0 and "--with-browser" in r.stdout
    r = _sh(str(INSTALL), "--bogus")
    assert r.returncode != 0 and "unknown option '--bogus'" in r.stderr
    r = _sh(str(INSTALL), "--system-only", "--python-only")
    assert r.returncode != 0 and "exclude each other" in r.stderr
    r = _sh(str(INSTALL), "--python-only", "--python", "/nonexistent/python3")
    assert r.returncode != 0


def _installed(pkg: str) -> bool:
    if shutil.which("dpkg-query") is None:
        return False
    r = subprocess.run(
        ["dpkg-query", "-W", "-f=${Status}", pkg], capture_output=True, text=True, check=False
    )
    return "install ok installed" in r.stdout


@pytest.mark.skipif(
    not all(_installed(p) for p in (*BASE_PACKAGES, "build-essential", "curl", "ca-certificates")),
    reason="system packages not installed here (the script would call apt-get)",
)
def test_system_step_is_idempotent():
    # With everything present the step must not touch apt (works offline, fast).
    r = _sh(str(INSTALL), "--system-only")
    assert r.returncode == 0, r.stderr
    assert "already installed" in r.stdout and "apt-get install" not in r.stdout


def test_ci_runs_the_script_the_linters_and_the_readme_test_command():
    text = CI.read_text()
    assert "scripts/install.sh --ci --with-browser" in text
    # The README's test command (pytest_phase), once on the whole suite with the benchmark data
    # hidden as on a fresh clone without ../shared, then on the tests that read the data.
    assert re.search(r'^ +OPENBLAS_NUM_THREADS=1 python -m pytest -q "\$@"$', text, re.M)
    hidden = r'^TSVEC_DATA_DIR="\$no_data" TSVEC_MESH_DIR="\$no_data" pytest_phase$'
    assert re.search(hidden, text, re.M)
    assert re.search(r"^ +TSVEC_REQUIRE_DATA=1 pytest_phase -m data$", text, re.M)
    assert "hadolint" in text and "Dockerfile" in text and "ruff check ." in text
    assert "rc -eq 5" in text  # "no tests collected" fails the run


def test_dockerfile_contract():
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.11-slim-bookworm$", text, re.M)
    assert "scripts/install.sh --system-only" in text and "scripts/install.sh --python-only" in text
    assert re.search(r"^EXPOSE 8080$", text, re.M)
    assert re.search(r'^VOLUME \["/data"\]$', text, re.M)
    assert "HEALTHCHECK" in text and "http://127.0.0.1:8080/" in text
    user = re.findall(r"^USER (\S+)$", text, re.M)
    assert user and user[-1].split(":")[0] not in ("root", "0")
    assert (
        'CMD ["tsvec", "serve", "--headless", "--host", "0.0.0.0", "--port", "8080", '
        '"--data-dir", "/data"]' in text
    )
    ignore = (REPO / ".dockerignore").read_text().split()
    assert ".git" in ignore and "artifacts" in ignore
    assert "README.md" not in ignore and "pyproject.toml" not in ignore  # the build needs them
