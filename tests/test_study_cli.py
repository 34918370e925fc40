"""`teleop study ...`: the studies run through the command table with the arguments their own
`__main__` took, and a bad value is one line and exit 2."""

import pytest

from common.cli.main import main

pytestmark = pytest.mark.pure


def test_study_delay_prints_a_row_per_cell_of_the_grid(capsys):
    rc = main(["study", "delay", "--modes", "plain,matched", "--estimators", "dob",
               "--delays-ms", "0,5", "--stiffness", "200", "--set", "sim.duration_s=0.3"])
    assert rc == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    header, cells = rows[0], rows[1:]
    assert header.startswith("| mode | estimator | delay ms | stiffness |")
    labels = [tuple(c.strip() for c in row.strip("|").split("|")[:4]) for row in cells]
    assert labels == [("plain", "dob", "0", "200"), ("plain", "dob", "5", "200"),
                      ("matched", "dob", "0", "200"), ("matched", "dob", "5", "200")]


@pytest.mark.parametrize("argv, named", [
    (["study", "delay", "--set", "env.stiffness=-5"], "env.stiffness"),
    (["study", "floor", "lag", "--set", "env.stiffness=-5"], "env.stiffness"),
    (["study", "noise", "--set", "env.stiffness=-5"], "env.stiffness"),
    (["study", "arm", "--home", "1,x"], "--home"),
    (["study", "arm", "--duration", "0.2"], "--settle"),
])
def test_a_bad_value_is_one_line_and_exit_2(capsys, argv, named):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert named in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
