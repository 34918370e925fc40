"""A CAN side on Table II's gains whose motor's inertia is known and far from the paper's joint
says so at start, with the setting that derives the gains (common/runtime/gains_fit.py); the
shipped motor files derive theirs."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.config import load_config
from common.runtime.gains_fit import gains_warning, table2_inertia_kg_m2

pytestmark = pytest.mark.pure

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
DM = DEPLOY / "master-can-dm4310.toml"


def test_table2_on_a_j4310_warns_with_the_fix():
    cfg = load_config(DM, ['gains.derive="table2"'])
    w = gains_warning(cfg)
    assert "0.0143 kg·m²" in w and "0.0018 kg·m²" in w and "(0.13×)" in w, w
    assert '--set gains.derive="identified"' in w and "teleop can identify --write" in w
    assert "\n" not in w


@pytest.mark.parametrize("inertia, warns", [
    (0.0143, False), (0.0143 * 1.99, False), (0.0143 / 1.99, False),
    (0.0143 * 2.01, True), (0.0143 / 2.01, True)])
def test_within_twice_the_papers_joint_says_nothing(inertia, warns):
    cfg = load_config(DM, ['gains.derive="table2"', f"identified.inertia_kg_m2={inertia}"])
    assert table2_inertia_kg_m2(cfg) == pytest.approx(0.0025 * 0.1 * 57.29577951308232)
    assert bool(gains_warning(cfg)) is warns


@pytest.mark.parametrize("sets", [
    [],                                                   # the file's own: derived gains
    ['gains.derive="table2"', "identified.inertia_kg_m2=0"],   # the inertia is not known
    ['gains.derive="table2"', 'actuator.kind="sim"']])         # not a motor
def test_no_warning_where_the_gains_are_derived_or_the_motor_unknown(sets):
    assert gains_warning(load_config(DM, sets)) == ""


@pytest.mark.parametrize("path", sorted(DEPLOY.glob("*-can-*.toml")), ids=lambda p: p.name)
def test_each_shipped_motor_file_runs_gains_fit_for_its_motor(path):
    cfg = load_config(path)
    if cfg.actuator.kind == "sim":
        return
    # the simulated pair's files (*-can-sim) describe the paper's plant: Table II is its own
    if path.name.endswith("-can-sim.toml"):
        assert gains_warning(cfg) == ""
        return
    assert cfg.gains.derive == "identified" and cfg.identified.inertia_kg_m2 > 0
    text = path.read_text()
    assert "datasheet" in text and "teleop can identify" in text     # where the figures come from
    assert "--config id-" in text                                    # the run command has it
