"""Claims on the laws a shared cache is missing: a law another process is solving is waited for, not solved again."""

import numpy as np

from solvers.mpc import ExplicitMPC, MPCSettings
from solvers.mpc.law_claims import LawClaims

from explicit_cases import controller_arguments


def test_a_law_another_process_is_solving_is_waited_for_not_solved_again(tmp_path):
    """Processes sharing a law cache solve each law once: while another holds the claim on a law (its lock),
    prepare waits, then loads the law that process saved; with the claim released unsaved, it solves it."""
    import fcntl
    import threading
    import time

    _, arguments = controller_arguments("mimo_paper")
    settings = MPCSettings(horizon=2, control_horizon=1)
    solved_elsewhere = ExplicitMPC(*arguments, settings)
    solved_elsewhere.prepare([0])
    law_file = tmp_path / f"explicit_{solved_elsewhere.law_key(0)}.npz"
    foreign = open(tmp_path / f".{law_file.name}.lock", "a")  # another open file: a claim as another process's
    fcntl.flock(foreign, fcntl.LOCK_EX)
    with LawClaims({0: law_file, 1: tmp_path / "explicit_other.npz"}) as claims:
        assert claims.split([0, 1]) == ([1], [0])
    waiting = ExplicitMPC(*arguments, settings)
    reports = []
    worker = threading.Thread(target=lambda: reports.append(waiting.prepare([0], cache_dir=tmp_path)))
    worker.start()
    time.sleep(1.0)
    assert worker.is_alive() and not law_file.exists()  # waiting on the claim, not solving
    solved_elsewhere.laws[0].save(law_file)
    foreign.close()  # the claim released
    worker.join(timeout=60)
    assert not worker.is_alive() and reports[0].loaded == 1 and reports[0].solved == 0
    np.testing.assert_array_equal(waiting.laws[0].E, solved_elsewhere.laws[0].E)
    law_file.unlink()
    foreign = open(tmp_path / f".{law_file.name}.lock", "a")
    fcntl.flock(foreign, fcntl.LOCK_EX)
    threading.Timer(0.5, foreign.close).start()  # released without a law: this process solves it
    report = ExplicitMPC(*arguments, settings).prepare([0], cache_dir=tmp_path)
    assert report.solved == 1 and report.loaded == 0 and law_file.is_file()


