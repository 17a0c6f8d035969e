"""`make setup` is idempotent: run after the set-up that `make test` did, it
finds everything in place and changes nothing."""
import subprocess

from .conftest import ROOT


def test_second_setup_changes_nothing():
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.startswith("[setup]")]
    assert len(lines) == 1 and "ready" in lines[0], proc.stdout
