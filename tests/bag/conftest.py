from pathlib import Path

import pytest

from smvs_cli.bag.sim_log import write_sim_bag
from smvs_cli.config import load_task, replace_task
from smvs_cli.sim import SimResult, simulate


@pytest.fixture(scope="session")
def short_run() -> SimResult:
    """A 0.3 s tracking run of smc-jerk and cont-acc (one batch)."""
    base = replace_task(load_task("tracking"), duration_s=0.3)
    return simulate(
        [replace_task(base, controller="smc-jerk"), replace_task(base, controller="cont-acc")]
    )


@pytest.fixture(scope="session")
def short_bag(short_run: SimResult, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "run.mcap"
    write_sim_bag(path, short_run, 0, command_line="smvs test")
    return path
