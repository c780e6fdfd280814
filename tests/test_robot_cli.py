"""`harvest robot`: JSON keys and typed errors."""
import json

import numpy as np

from harvest.app.cli import main
from harvest.planning.crops_arm import dh_fk


def test_fk_json_matches_dh(capsys):
    q = [0.1, 0.2, -0.3, 0.4, 0.1, -0.2, 0.3, 0.1, 0.2]
    assert main(["robot", "fk", "--robot", "crops", "--q", ",".join(map(str, q)), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    t = np.array(out["base_T_ee"])
    f9 = dh_fk(np.array(q))[-1]
    np.testing.assert_allclose(t[:3, :3], f9[:3, :3], atol=1e-12)
    np.testing.assert_allclose(t[:3, 3], f9[:3, 3] + 0.13 * f9[:3, 2], atol=1e-12)


def test_wrong_joint_count_names_it(capsys):
    assert main(["robot", "fk", "--q", "0,0,0"]) == 2
    err = capsys.readouterr().err
    assert "9 joints" in err and "got 3" in err


def test_info_and_ik_json(capsys):
    assert main(["robot", "info", "--robot", "pprr", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["nq"] == 4
    assert main(["robot", "ik", "--robot", "ur5", "--xyz", "0.3,0.2,0.4", "--json"]) == 0
    ik = json.loads(capsys.readouterr().out)
    assert len(ik["solutions"]) >= 1


def test_numbers_are_taken_as_typed_even_when_the_first_is_negative(capsys):
    """`--q -0.1,0.2,...` used to be read as an unknown option -0.1,... by argparse."""
    q = [-0.1, 0.2, -0.3, 0.4, 0.1, -0.2, 0.3, 0.1, 0.2]
    assert main(["robot", "fk", "--robot", "crops", "--q", ",".join(map(str, q)), "--json"]) == 0
    t = np.array(json.loads(capsys.readouterr().out)["base_T_ee"])
    f9 = dh_fk(np.array(q))[-1]
    np.testing.assert_allclose(t[:3, 3], f9[:3, 3] + 0.13 * f9[:3, 2], atol=1e-12)
    assert main(["robot", "ik", "--robot", "ur5", "--xyz", "-0.3,0.2,0.4", "--rpy", "-.5,0,0", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["solutions"]) >= 1


def test_a_negative_value_is_not_glued_to_a_flag():
    from harvest.app.cli import attach_negative_values

    assert attach_negative_values(["robot", "fk", "--q", "-0.1,0.2"], {"--q"}) == ["robot", "fk", "--q=-0.1,0.2"]
    assert attach_negative_values(["--json", "-1"], {"--q"}) == ["--json", "-1"]
    assert attach_negative_values(["--q", "-x"], {"--q"}) == ["--q", "-x"]       # an option, not a number
