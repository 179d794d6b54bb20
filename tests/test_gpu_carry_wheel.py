"""scripts/gpu_carry_wheel.sh: a wheel over one device call's carry limit, split into parts here and
joined, verified and installed over several "calls" (docs/gpu.md "Carrying warp-lang").

Each call is simulated by a carry dir holding one part (and the manifest), as a device call that
carries only those paths sees it; /tmp/wheel_parts and /tmp/site are the test's own dirs. The wheel
is a real one (a package padded with 3 MB of incompressible bytes, stored), split at 1 MB.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "gpu_carry_wheel.sh"
NAME = "carrytest-0.1-py3-none-any.whl"


def _wheel(path: Path) -> Path:
    files = {
        "carrytest/__init__.py": b"VALUE = 42\n",
        "carrytest/blob.bin": os.urandom(3_000_000),
        "carrytest-0.1.dist-info/METADATA": b"Metadata-Version: 2.1\nName: carrytest\nVersion: 0.1\n",
        "carrytest-0.1.dist-info/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
    }
    record = "".join(f"{n},sha256={hashlib.sha256(b).hexdigest()},{len(b)}\n" for n, b in files.items())
    files["carrytest-0.1.dist-info/RECORD"] = (record + "carrytest-0.1.dist-info/RECORD,,\n").encode()
    whl = path / NAME
    with zipfile.ZipFile(whl, "w", zipfile.ZIP_STORED) as z:
        for n, b in files.items():
            z.writestr(n, b)
    return whl


def _run(*args, env, check=None):
    res = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, env=env, cwd=REPO)
    if check is not None:
        assert res.returncode == check, res.stdout + res.stderr
    return res


@pytest.fixture
def setup(tmp_path):
    env = dict(os.environ, PART_MB="1", WHEEL_PARTS=str(tmp_path / "wheel_parts"),
               WHEEL_SITE=str(tmp_path / "site"), PYTHON=sys.executable)
    whl = _wheel(tmp_path)
    carry = tmp_path / "carry"
    out = _run("split", str(whl), str(carry), env=env, check=0).stdout
    parts = sorted(carry.glob(NAME + ".part.*"))
    assert len(parts) == 4 and all(p.stat().st_size <= 1_000_000 for p in parts), out
    assert out.count("carry: [") == 4
    return env, tmp_path, carry, parts


def _call(tmp_path: Path, carry: Path, part: Path) -> Path:
    """The working tree of one device call: the manifest and one part."""
    call = tmp_path / f"call_{part.name[-2:]}"
    call.mkdir()
    shutil.copy(carry / "manifest.sha256", call)
    shutil.copy(part, call)
    return call


def test_parts_over_calls_join_verify_and_install(setup):
    env, tmp_path, carry, parts = setup
    order = [parts[2], parts[0], parts[3]]  # any order; the last one completes the set
    for i, part in enumerate(order):
        res = _run("receive", str(_call(tmp_path, carry, part)), env=env, check=3)
        assert f"waiting for {len(parts) - i - 1} more part(s)" in res.stdout
    assert not (tmp_path / "site").exists()
    res = _run("receive", str(_call(tmp_path, carry, parts[1])), env=env, check=0)
    assert f"installed {NAME}" in res.stdout
    joined = tmp_path / "wheel_parts" / NAME
    assert joined.read_bytes() == (tmp_path / NAME).read_bytes()
    probe = subprocess.run([sys.executable, "-c", "import carrytest; print(carrytest.VALUE)"],
                           env=dict(env, PYTHONPATH=str(tmp_path / "site")), capture_output=True, text=True)
    assert probe.stdout.strip() == "42", probe.stderr
    # A further call (say, the next stage's) finds it installed and changes nothing.
    assert "already installed" in _run("receive", str(carry), env=env, check=0).stdout


def test_corrupt_part_is_refused_and_nothing_installed(setup):
    env, tmp_path, carry, parts = setup
    for part in parts[:3]:
        _run("receive", str(_call(tmp_path, carry, part)), env=env, check=3)
    bad = _call(tmp_path, carry, parts[3])
    data = bytearray((bad / parts[3].name).read_bytes())
    data[100] ^= 0xFF
    (bad / parts[3].name).write_bytes(bytes(data))
    res = _run("receive", str(bad), env=env, check=2)
    assert "sha256 mismatch" in res.stderr and parts[3].name in res.stderr
    assert not (tmp_path / "site").exists() and not (tmp_path / "wheel_parts" / parts[3].name).exists()
    # Carrying the good part again completes the install.
    good = tmp_path / "again"
    good.mkdir()
    shutil.copy(parts[3], good)  # the manifest is kept on the machine from the earlier calls
    assert "installed" in _run("receive", str(good), env=env, check=0).stdout


def test_bad_input_is_refused(setup):
    env, tmp_path, carry, parts = setup
    res = _run("split", str(tmp_path / NAME), str(carry), env=env, check=2)
    assert "not empty" in res.stderr
    assert len(list(carry.glob(NAME + ".part.*"))) == 4  # nothing overwritten
    assert "no such wheel" in _run("split", str(tmp_path / "missing.whl"), env=env, check=2).stderr
    assert "manifest.sha256 in this call" in _run("receive", str(tmp_path / "empty"), env=dict(
        env, WHEEL_PARTS=str(tmp_path / "fresh")), check=2).stderr
