import os

import pytest

from smvs_cli.config import (
    ConfigError,
    TaskConfig,
    config_dir,
    from_mapping,
    load_camera,
    load_robot,
    load_target,
    load_task,
    load_yaml,
)


def test_shipped_configs_load_from_any_working_directory(tmp_path):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert (config_dir() / "tasks" / "tracking.yaml").is_file()
        assert load_task("tracking").gains.ka == 0.4
        assert load_task("positioning").gains.ka == 5.0
        assert load_robot().base_height_m == 1.417
        assert load_camera("webcam").fx_px == 710.1
        assert len(load_target("screen_square").points_m) == 4
    finally:
        os.chdir(cwd)


def test_unknown_key_is_rejected_with_its_location():
    data = load_yaml(config_dir() / "tasks" / "tracking.yaml")
    data["gains"]["kj1_typo"] = 2.0
    with pytest.raises(ConfigError, match=r"f.yaml: gains: unknown key 'kj1_typo'"):
        from_mapping(TaskConfig, data, "f.yaml:")
    del data["gains"]["kj1_typo"]
    del data["robot"]
    with pytest.raises(ConfigError, match=r"f.yaml: robot: missing required key"):
        from_mapping(TaskConfig, data, "f.yaml:")


def test_wrong_type_is_named(tmp_path):
    p = tmp_path / "t.yaml"
    text = (config_dir() / "tasks" / "tracking.yaml").read_text()
    p.write_text(text.replace("ts_s: 0.001", "ts_s: fast"))
    with pytest.raises(ConfigError, match=r"ts_s: expected a number, got 'fast'"):
        load_task(p)


def test_negative_sampling_time_is_rejected(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text((config_dir() / "tasks" / "tracking.yaml").read_text().replace("0.001", "-0.001"))
    with pytest.raises(ConfigError, match="ts_s"):
        load_task(p)


def test_unknown_shipped_name_lists_the_available_ones():
    with pytest.raises(ConfigError, match="tracking"):
        load_task("trackin")


def test_kj1_defaults_to_damping_1_5():
    g = load_task("tracking").gains
    assert g.kj1 is None
    assert g.kj1_value == pytest.approx(3 * 0.4**0.5)


def test_installed_package_finds_its_configs_outside_the_repo(tmp_path):
    """In a subprocess started elsewhere (as after `pip install .`), configs still load."""
    import subprocess
    import sys

    code = (
        "from smvs_cli.config import config_dir, load_task; "
        "print(config_dir()); print(load_task('tracking').task)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.split()[-1] == "tracking"
