"""Config loading: the shipped file, environment overrides, and one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rog_cell.cell.config import CellConfig, default_config_path, load_config, resolve_path
from rog_cell.cell.errors import ConfigError


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "cell.yaml"
    p.write_text(text, encoding="utf-8")
    return p


def test_shipped_config_is_the_simulated_cell() -> None:
    cfg = load_config(default_config_path(), env={})
    assert cfg.drivers() == {"robot": "sim", "gripper": "sim", "camera": "sim"}
    assert cfg.server.host == "127.0.0.1"
    assert resolve_path(cfg, cfg.kinematics.urdf).name == "fr5.urdf"
    T = cfg.kinematics.T_co_g.matrix()
    assert T.shape == (4, 4) and np.allclose(T[:3, :3], np.eye(3))


def test_shipped_file_matches_model_defaults() -> None:
    """config/cell.yaml documents the defaults: loading it must equal the bare defaults."""
    from_file = load_config(default_config_path(), env={})
    defaults = CellConfig()
    assert from_file.model_dump(exclude={"name"}) == defaults.model_dump(exclude={"name"})


def test_empty_file_gives_defaults(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, ""), env={})
    assert cfg.motion.control_rate_hz == 125.0
    assert cfg.source.endswith("cell.yaml")


def test_environment_overrides_file(tmp_path: Path) -> None:
    path = write(tmp_path, "server:\n  port: 9000\nmotion:\n  speed_override_pct: 80\n")
    env = {"ROG_CELL_SERVER__PORT": "9100", "ROG_CELL_CAMERA__NOISE__ENABLED": "false", "OTHER": "x"}
    cfg = load_config(path, env=env)
    assert cfg.server.port == 9100
    assert cfg.motion.speed_override_pct == 80
    assert cfg.camera.noise.enabled is False


def test_config_path_from_environment(tmp_path: Path) -> None:
    path = write(tmp_path, "name: from-env\n")
    assert load_config(env={"ROG_CELL_CONFIG": str(path)}).name == "from-env"


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ("robot:\n  kind: sim\n  time_scale: -1\n", "robot.time_scale", "greater than 0"),
        ("robot:\n  kind: ur5\n", "robot", "does not match"),
        ("server:\n  prot: 1\n", "server.prot", "unknown key"),
        ("motion:\n  max_velocity_rad_s: [1, 2, 3]\n", "motion.max_velocity_rad_s", "wrong number of values"),
        ("motion:\n  max_jerk_rad_s3: [1, 1, 1, 1, 1, .nan]\n", "motion.max_jerk_rad_s3.5", "finite"),
        ("motion:\n  max_jerk_rad_s3: [1, 1, 1, 1, 1, 0]\n", "motion.max_jerk_rad_s3", "> 0"),
        ("server: [1, 2]\n", "server", "valid dictionary"),
    ],
)
def test_bad_values_name_file_key_and_reason(tmp_path: Path, text: str, key: str, reason: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path, env={})
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}: ")
    assert reason in message
    assert info.value.key == key


def test_bad_environment_value_names_the_variable(tmp_path: Path) -> None:
    path = write(tmp_path, "")
    with pytest.raises(ConfigError) as info:
        load_config(path, env={"ROG_CELL_SERVER__PORT": "70000"})
    assert str(info.value).startswith("environment ROG_CELL_SERVER__PORT: server.port: ")


def test_unparseable_yaml_gives_line(tmp_path: Path) -> None:
    path = write(tmp_path, "server:\n  port: [1, 2\n")
    with pytest.raises(ConfigError) as info:
        load_config(path, env={})
    assert "line " in info.value.key
    assert "invalid YAML" in str(info.value)


def test_missing_file_and_non_mapping(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml", env={})
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(write(tmp_path, "- 1\n- 2\n"), env={})


def test_relative_paths_resolve_next_to_the_file_first(tmp_path: Path) -> None:
    (tmp_path / "my.urdf").write_text("<robot/>")
    cfg = load_config(write(tmp_path, "kinematics:\n  urdf: my.urdf\n"), env={})
    assert resolve_path(cfg, cfg.kinematics.urdf) == tmp_path / "my.urdf"
