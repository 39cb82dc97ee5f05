"""The installed ``planrl`` script, not ``python -m``: env ids from the working directory still import."""

from __future__ import annotations

import subprocess
import sys

from tests.services.conftest import REPO, TOY_ENV, wait_until


def test_the_script_imports_env_modules_from_the_working_directory(tmp_path):
    # Like the installed script: its own folder first on sys.path, which holds the packages but not tests/.
    for package in ("services", "common"):
        (tmp_path / package).symlink_to(REPO / package)
    script = tmp_path / "planrl"
    script.write_text("import sys\nfrom services.cli import main\nsys.exit(main())\n")
    log = tmp_path / "actor.log"
    with log.open("w") as out:
        actor = subprocess.Popen([sys.executable, str(script), "actor", "--set", f'env_id="{TOY_ENV}"',
                                  "--set", "in_process=true", "--set", "num_envs=1"],
                                 cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: "waiting for weights" in log.read_text() or actor.poll() is not None, 60,
                   "the actor to make its env", log.read_text)
    finally:
        actor.terminate()
        actor.wait(30)
    assert "waiting for weights" in log.read_text(), log.read_text()
