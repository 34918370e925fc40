import dataclasses
import subprocess
import tomllib

import pytest

from common.config import Config, all_keys, load_config, to_toml, with_overrides
from common.errors import ConfigError

from conftest import teleop_cmd

pytestmark = pytest.mark.system


def test_defaults_are_table_ii():
    c = Config()
    assert (c.nominal.mass, c.nominal.damping, c.bilateral.kp, c.bilateral.kd) == (0.0025, 0.04, 2.0, 0.05)
    assert (c.estimator.dob_gain, c.estimator.gamma, c.estimator.psi_leak) == (100.0, 3.8, 100.0)
    assert (c.estimator.adapt_threshold, c.estimator.adapt_floor, c.estimator.phi_max) == (0.13, 0.001, 0.5)


@pytest.mark.parametrize("item, words", [
    ("env.stiffnes=3", ["stiffnes", "env"]),
    ("env.stiffness=abc", ["env.stiffness", "abc"]),
    ("env.stiffness=-1", ["env.stiffness", "-1"]),
    ("estimator.kind=foo", ["estimator.kind", "foo", "asmado"]),
    ("link.loss=1.5", ["link.m2s.loss", "1.5"]),
    ("sim.substeps=1.5", ["sim.substeps", "1.5"]),
    ("nosuch.key=1", ["nosuch"]),
    ("novalue", ["KEY=VALUE"]),
])
def test_bad_keys_and_values_name_the_key(item, words):
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=[item])
    msg = str(ei.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_link_alias_sets_both_directions_and_direction_override_wins():
    c = load_config(overrides=["link.delay_ms=7", "link.s2m.delay_ms=3"])
    assert c.link.m2s.delay_ms == 7.0 and c.link.s2m.delay_ms == 3.0


def test_toml_round_trip(tmp_path):
    c = load_config(overrides=["env.stiffness=2000", "estimator.kind=dob", "link.loss=0.1"])
    p = tmp_path / "c.toml"
    p.write_text(to_toml(c))
    assert load_config(p) == c
    assert set(all_keys(c)) >= {"estimator.kind", "env.stiffness", "env.wall_position", "env.damping",
                                "plant.mass", "plant.damping", "link.m2s.delay_ms", "measurement.mode",
                                "sim.duration_s"}


def test_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[env\nstiffness = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")


def test_cross_checks():
    with pytest.raises(ConfigError, match="phi_max"):
        load_config(overrides=["estimator.phi_max=0.0001"])
    with pytest.raises(ConfigError, match="burst_length"):
        load_config(overrides=["link.loss=0.8", "link.loss_model=gilbert_elliott",
                               "link.burst_length=1"])


def test_with_overrides_keeps_the_rest():
    c = with_overrides(load_config(overrides=["env.stiffness=20"]), ["estimator.kind=dob"])
    assert c.env.stiffness == 20.0 and c.estimator.kind == "dob"


def test_cli_config_error_is_one_line_exit_2():
    r = subprocess.run([*teleop_cmd(), "sim", "--set", "env.stiffness=oops"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "env.stiffness" in r.stderr
    assert "Traceback" not in r.stderr


def test_config_show_parses_back():
    r = subprocess.run([*teleop_cmd(), "config", "show", "--set", "env.stiffness=2000"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    data = tomllib.loads(r.stdout)
    assert data["env"]["stiffness"] == 2000.0
    assert data["estimator"]["kind"] == "asmado"


def test_config_files_compose_later_wins_and_set_wins_last(tmp_path):
    a = tmp_path / "net.toml"
    a.write_text('[link]\nshared_clock = false\ndelay_ms = 4\n[env]\nstiffness = 100.0\n'
                 'wall_position = 2.0\n')
    b = tmp_path / "motor.toml"
    b.write_text('[env]\nstiffness = 300.0\n[link.s2m]\ndelay_ms = 9\n')
    from common.config import load_layers
    cfg, src = load_layers([a, b], ["env.wall_position=5"])
    assert cfg.link.shared_clock is False and cfg.env.stiffness == 300.0
    assert cfg.link.m2s.delay_ms == 4 and cfg.link.s2m.delay_ms == 9
    assert cfg.env.wall_position == 5.0
    assert src["link.shared_clock"] == f"file {a}" and src["env.stiffness"] == f"file {b}"
    assert src["env.wall_position"] == "--set" and src["env.damping"] == "default"
    assert src["link.s2m.delay_ms"] == f"file {b}" and src["link.m2s.delay_ms"] == f"file {a}"
    # the order of the files is what decides
    assert load_config([b, a]).env.stiffness == 100.0


def test_config_show_says_where_each_value_came_from(tmp_path, capsys):
    import json
    from common.cli.main import main
    a = tmp_path / "a.toml"
    a.write_text('[env]\nstiffness = 123.0\n')
    b = tmp_path / "b.toml"
    b.write_text('[env]\ndamping = 0.5\n')
    assert main(["config", "show", "--config", str(a), "--config", str(b),
                 "--set", "env.damping=0.7", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["env.stiffness"] == {"value": 123.0, "source": f"file {a}"}
    assert shown["env.damping"] == {"value": 0.7, "source": "--set"}
    assert shown["env.wall_position"]["source"] == "default"
    assert main(["config", "show", "--config", str(a)]) == 0
    toml_text = capsys.readouterr().out
    line = next(ln for ln in toml_text.splitlines() if ln.startswith("stiffness = 123.0"))
    assert f"[file {a}]" in line
    assert main(["config", "show", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_the_simulated_drive_has_its_own_section_and_old_keys_name_the_new_one(tmp_path):
    c = load_config(overrides=["can.sim.inertia_kg_m2=2e-4", "can.sim.fault=error"])
    assert c.can.sim.inertia_kg_m2 == 2e-4 and c.can.sim.fault == "error"
    assert not any(k.startswith("can.sim_") for k in all_keys(c))
    old = tmp_path / "old.toml"
    old.write_text("[can]\nsim_inertia_kg_m2 = 2e-4\n")
    for where in ({"path": old}, {"overrides": ["can.sim_inertia_kg_m2=2e-4"]}):
        with pytest.raises(ConfigError) as ei:
            load_config(**where)
        assert str(ei.value) == ("config key 'can.sim_inertia_kg_m2' moved to "
                                 "'can.sim.inertia_kg_m2'")
    with pytest.raises(ConfigError, match=r"^config key 'joint\[1\]\.can\.sim_wall' moved to "
                                          r"'joint\[1\]\.can\.sim\.wall'$"):
        load_config(overrides=["joints=2", "joint=[{}, {can = {sim_wall = true}}]"])
    with pytest.raises(ConfigError, match=r"'can.sim.fault': 'melt' is not one of none, no_reply"):
        load_config(overrides=["can.sim.fault=melt"])


def test_protocol_keys_sit_in_can_and_their_choices_come_from_the_registries():
    from common.config import ACTUATOR_KINDS, CanConfig
    from common.motors import protocols
    from common.motors.protocols.mit.codec import PROFILES
    fields = {f.name for f in dataclasses.fields(CanConfig)}
    for spec in protocols.every():                # each protocol's keys are [can] keys
        assert {f.name for f in dataclasses.fields(spec.keys())} <= fields
    assert ACTUATOR_KINDS == ("sim", *protocols.PROTOCOLS)
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=['actuator.kind="canopen"'])
    assert str(ei.value).endswith("is not one of " + ", ".join(ACTUATOR_KINDS))
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=['can.profile="dm-x"'])
    assert str(ei.value).endswith("is not one of " + ", ".join(PROFILES))


def test_config_show_round_trips_the_can_sections(tmp_path):
    r = subprocess.run([*teleop_cmd(), "config", "show", "--set", "can.sim.timeout_s=0.2",
                        "--set", "can.node_id=3"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    data = tomllib.loads(r.stdout)
    assert data["can"]["sim"]["timeout_s"] == 0.2 and data["can"]["node_id"] == 3
    p = tmp_path / "shown.toml"
    p.write_text(r.stdout)
    assert load_config(p) == load_config(overrides=["can.sim.timeout_s=0.2", "can.node_id=3"])
