"""Gains from the motor (common.control.derive): the rule on its own (units, which gain keeps
what, the sources `config show` names); the batch simulator on joints of 5×, 2.5×, 0.5× and 0.2×
the paper's inertia and with a quarter and four times its damping, each within 2× of the
paper-plant run's sync error where Table II's gains on the 0.2× joint diverge and trip the
guard; and a pair on simulated drives configured only by `teleop can identify` on each side's
drive and the derived gains, at 5× and 0.2×, stable and within 2× of the paper-plant pair."""

from __future__ import annotations

import json
import math
import uuid

import pytest

import realtime_runs as rr

from common.cli.main import main
from common.config import Config, load_config, load_layers
from common.control.derive import FORCE_KEYS, derived_keys, inertia_ratio

pytestmark = pytest.mark.system

DERIVE = ['gains.derive="identified"']
KT, KP = 0.1, 180.0 / math.pi                       # the shipped scale: N·m per unit, deg per rad
J_PAPER = 0.0025 * KT * KP                          # Table II's M_n = 0.0025 at the joint (kg·m²)
B_PAPER = 0.04 * KT * KP                            # and its B_n (N·m·s/rad)


def identified(j, b, c=0.0) -> list[str]:
    return [*DERIVE, f"identified.inertia_kg_m2={j}", f"identified.damping_nm_s_rad={b}",
            f"identified.coulomb_nm={c}"]


def test_the_papers_joint_identified_gives_table_two_back():
    cfg = load_config(None, identified(J_PAPER, B_PAPER))
    ref = Config()
    assert cfg.nominal.mass == pytest.approx(ref.nominal.mass, rel=1e-12)
    assert cfg.nominal.damping == pytest.approx(ref.nominal.damping, rel=1e-12)
    for key, (value, _) in derived_keys(cfg).items():
        section, name = key.split(".")
        assert value == pytest.approx(getattr(getattr(ref, section), name), rel=1e-9), key


@pytest.mark.parametrize("s", [0.2, 5.0])
def test_each_gain_keeps_its_bandwidth_or_ratio(s):
    b = 0.5 * s * B_PAPER                             # half the paper's damping per inertia
    cfg = load_config(None, identified(s * J_PAPER, b, 0.02))
    ref = Config()
    n, bl = cfg.nominal, cfg.bilateral
    assert inertia_ratio(cfg) == pytest.approx(s)
    assert n.coulomb == pytest.approx(0.02 / KT)
    # the error mode M ë + (B + 2 k_d) ė + 2 k_p e keeps its ω and its damping ratio
    assert bl.kp / n.mass == pytest.approx(ref.bilateral.kp / ref.nominal.mass)
    assert (n.damping + 2 * bl.kd) / n.mass == pytest.approx(
        (ref.nominal.damping + 2 * ref.bilateral.kd) / ref.nominal.mass)
    assert bl.u_max == ref.bilateral.u_max            # the simulated plant's limit
    for key in FORCE_KEYS:
        section, name = key.split(".")
        assert getattr(getattr(cfg, section), name) == pytest.approx(
            s * getattr(getattr(ref, section), name)), key
    # rates and velocity thresholds are the paper's
    for key in ("slope", "psi_leak", "adapt_threshold", "asmo_leak"):
        assert getattr(cfg.estimator, key) == getattr(ref.estimator, key)
    # ς keeps its ratio to the contact frequency √(K_e / M) of the same wall
    assert cfg.estimator.dob_gain * n.mass ** 0.5 == pytest.approx(
        ref.estimator.dob_gain * ref.nominal.mass ** 0.5)
    assert cfg.estimator.r4 == pytest.approx(ref.estimator.r4 * s ** (1 - ref.estimator.alpha2))


def test_a_motor_caps_u_max_at_its_torque_limit_and_keys_set_by_hand_win():
    cfg, src = load_layers([], [*identified(5 * J_PAPER, 5 * B_PAPER), 'actuator.kind="mit"',
                                "bilateral.kp=7"])
    assert cfg.bilateral.u_max == pytest.approx(cfg.can.max_torque_nm / KT)
    assert cfg.bilateral.kp == 7 and src["bilateral.kp"] == "--set"
    assert src["nominal.mass"] == "identified" and src["bilateral.kd"] == "derived"
    assert src["identified.inertia_kg_m2"] == "--set" and src["env.stiffness"] == "default"


def test_config_show_names_identified_and_derived(capsys, tmp_path):
    frag = tmp_path / "id.toml"
    frag.write_text(f'[identified]\ninertia_kg_m2 = {J_PAPER / 5}\ndamping_nm_s_rad = 0.01\n'
                    '[gains]\nderive = "identified"\n')
    assert main(["config", "show", "--json", "--config", str(frag)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["nominal.mass"]["source"] == "identified"
    assert shown["bilateral.kp"] == {"value": pytest.approx(0.4), "source": "derived"}
    assert shown["identified.inertia_kg_m2"]["source"] == f"file {frag}"
    assert main(["config", "show", "--config", str(frag)]) == 0
    toml = capsys.readouterr().out
    assert any(line.startswith("kp = ") and "[derived]" in line for line in toml.splitlines())


def test_derive_without_an_identified_model_is_a_one_line_error(capsys):
    assert main(["config", "show", "--set", 'gains.derive="identified"']) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "identified.inertia_kg_m2" in err


# -- the rule in the batch simulator: more inertias and dampings --------------------------------

# A short form of Table I (rest, a push into the wall at 3°, a hold, a release). The rest lasts
# 2 s because over CAN the operator's clock starts at the master drive's enable, before the
# sides have coupled. Every run of this file uses it, the paper-plant references too.
SHORT = ['operator.kind="script"', "operator.script=[[2.0, 0.0], [3.5, 5.0], [5.0, 5.0], [5.5, 0.0]]"]
SHORT_S = 6.0


def plant_sets(j, b, c) -> list[str]:
    """The batch simulator's plant for a joint of (J, b, F_c) at the shipped scale."""
    k = KT * KP
    return [f"plant.mass={j / k}", f"plant.damping={b / k}", f"plant.coulomb={c / KT}"]


# (J, b, F_c) beyond the two the issue names: 2.5× and 0.5× the paper's inertia, the paper's
# with a quarter and with four times its damping, each with some Coulomb friction
MORE = {"2.5x": (2.5 * J_PAPER, 2.5 * B_PAPER, 0.02), "0.5x": (0.5 * J_PAPER, 0.5 * B_PAPER, 0.01),
        "damping/4": (J_PAPER, 0.25 * B_PAPER, 0.03), "damping*4": (J_PAPER, 4 * B_PAPER, 0.03),
        "5x": (5 * J_PAPER, 5 * B_PAPER, 0.02), "0.2x": (0.2 * J_PAPER, 0.2 * B_PAPER, 0.005)}


@pytest.mark.timeout(120)
def test_derived_gains_track_like_the_paper_on_other_joints_where_table_two_does_not():
    from sim.batch.experiment import run_batch
    from test_guard import first_trips
    run = [f"sim.duration_s={SHORT_S}", *SHORT]
    cfgs = [load_config(None, run)]
    for plant in MORE.values():
        cfgs.append(load_config(None, [*run, *plant_sets(*plant), *identified(*plant)]))
    light = load_config(None, [*run, *plant_sets(*MORE["0.2x"])])        # Table II on it
    res = run_batch([*cfgs, light], record=True)
    paper = res[0].metrics["max_sync_error_deg"]
    for name, r in zip(MORE, res[1:-1]):
        m = r.metrics
        print(name, "max sync", m["max_sync_error_deg"], "paper", paper)
        assert m["stable"] and m["max_sync_error_deg"] <= 2.0 * paper, name
    assert not res[-1].metrics["stable"]
    trips = first_trips([*cfgs, light], res, "s")     # the guard on the slave's command
    assert all(math.isnan(t) for t, _ in trips[:-1])                    # derived: no trip
    trip, sat = trips[-1]
    assert trip < sat + 0.5                                              # Table II: it trips


# -- a pair on simulated drives, configured by identify ------------------------------------------

PROTOCOL = "odrive"
LENIENT = ["can.watchdog_timeout_s=2.0", "can.reply_timeout_s=0.05", "can.max_missed_replies=200"]
# a pair is compared only on runs whose loops each missed at most 2.5 % of their deadlines
ATTEMPTS = 2         # a run that did not complete (a stall broke it) is run again


def identify_drive(role: str, plant, out_dir) -> str:
    """`teleop can identify` on a simulated drive of `plant` built from the side's shipped file,
    unloaded (no operator, no wall), on a virtual bus: the fragment file it writes."""
    from sim.drives.host import make_sim_can_motor
    from sim.drives.pair import ROLE_CONFIGS
    j, b, c = plant
    ch = f"dg-{uuid.uuid4().hex[:8]}"
    bus = ['can.interface="virtual"', f'can.channel="{ch}"', f'actuator.kind="{PROTOCOL}"']
    cfg = load_config(ROLE_CONFIGS[role], [*bus, f"can.sim.inertia_kg_m2={j}",
                                           f"can.sim.damping_nm_s_rad={b}", f"can.sim.coulomb_nm={c}",
                                           "can.sim.wall=false", "can.sim.operator=false",
                                           "can.sim.timeout_s=0.5"])
    frag = out_dir / f"identified-{role}.toml"
    argv = ["can", "identify", "--yes", "--config", str(ROLE_CONFIGS[role]), "--json", "--max-angle-deg",
            "20", "--torque-nm", "1.0", "--duration-s", "4", "--write", str(frag),
            *sum((["--set", s] for s in [*bus, *LENIENT]), [])]
    with make_sim_can_motor(PROTOCOL, cfg):
        for _ in range(3):
            # a stall of this 2-core host leaves holes in the samples and the fit refuses them
            # ("no fit"), or the torque held meanwhile carries a light joint past the speed
            # bound and identify stops: what a user does then, run it again
            rc = main(argv)
            if rc == 0:
                break
    assert rc == 0
    return str(frag)


def pair_runs(out, drive_sets: list[str], role_files=None, passed=None, attempts=ATTEMPTS
              ) -> list[rr.Attempt]:
    """Up to `attempts` runs of the pair, until one `passed` (`realtime_runs.attempts`; judged:
    each loop missed at most 2.5 % of its deadlines); each run's metrics and loop figures. A
    stall of the loaded VM breaks a run: the drive holds the last torque meanwhile, and on the
    0.2x joint a few force units held 20 ms are 1.4 rad/s, past the velocity limit; over a missed
    deadline that held torque moves the 0.2x joint 5x as far as the paper's, so on a host that
    did not keep up its stalls, not the gains, would be compared. Every attempt is printed."""
    from sim.commands.demo import run_can_pair
    from sim.logs.metrics import pair_metrics

    def run(i):
        o = out / f"attempt{i}"
        o.mkdir(parents=True)
        cfg, pair = run_can_pair(PROTOCOL, [*SHORT, f"runtime.duration_s={SHORT_S}", *drive_sets],
                                 o, None, drives="in-side", role_files=role_files)
        m = pair_metrics([str(p) for p in pair["logs"].values()], cfg.runtime.period_s,
                         cfg.runtime.duration_s, truth=pair["truth"])["metrics"]
        return {**m, "loops": {r: s["loop"] for r, s in pair["summaries"].items()}}

    return rr.attempts(run, passed or (lambda m: True),
                       lambda m: rr.host_kept_up(m["loops"]),
                       lambda m: {"max_sync_error_deg": m["max_sync_error_deg"], "stable": m["stable"],
                                  "overruns": {r: lp["overruns"] for r, lp in m["loops"].items()}},
                       deadlines=int(SHORT_S / Config().runtime.period_s), n=attempts)


@pytest.fixture(scope="module")
def paper_pair(tmp_path_factory) -> dict:
    """The paper-plant pair (Table II on the paper's joint, same drives, same short run): the
    first judged one of up to two, shared by both cases (a reference from a run the host did not
    keep up with would flatter the comparison); skips if none was."""
    tried = pair_runs(tmp_path_factory.mktemp("paper"), [], attempts=2,
                      passed=lambda m: rr.host_kept_up(m["loops"]))
    judged = [a for a in tried if a.passed]
    if not judged:
        pytest.skip(f"no paper-plant pair was judged (completed, at most "
                    f"{rr.MAX_MISSED_FRACTION:.1%} missed deadlines a loop): "
                    f"{[a.figures for a in tried]}")
    assert judged[-1].result["stable"], judged[-1].figures
    return judged[-1].result


@pytest.mark.realtime
@pytest.mark.timeout(400)
@pytest.mark.parametrize("case", ["5x", "0.2x"])
def test_a_pair_configured_by_identify_is_stable_and_tracks(case, paper_pair, tmp_path, capsys):
    """Each side's drive identified by `teleop can identify`, the pair run on the derived gains
    against drives of that joint: stable, and within 2x of the paper-plant pair's max sync
    error on one of up to three runs (`realtime_runs`: every run printed; skipped if every
    run that missed it was on a host that did not keep up)."""
    j, b, c = plant = MORE[case]
    files = {r: [identify_drive(r, plant, tmp_path)] for r in ("master", "slave")}
    capsys.readouterr()
    for r in files:
        got = load_config(files[r][0])
        assert got.identified.inertia_kg_m2 == pytest.approx(j, rel=0.1), r
        assert got.gains.derive == "identified"
    paper = paper_pair["max_sync_error_deg"]
    tried = pair_runs(tmp_path / "identified", [f"can.sim.inertia_kg_m2={j}",
                                                f"can.sim.damping_nm_s_rad={b}",
                                                f"can.sim.coulomb_nm={c}"], files,
                      passed=lambda m: m["stable"] and m["max_sync_error_deg"] <= 2.0 * paper,
                      attempts=3)
    print(case, "paper plant:", paper, "identified:", [a.figures for a in tried])
    for a in tried:
        if a.result is not None and a.kept_up:
            assert a.result["stable"], a.figures
    rr.judge(tried, f"{case}: an identified pair within 2x of the paper-plant pair's {paper}")
