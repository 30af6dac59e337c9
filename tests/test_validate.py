"""scripts/validate.py scores only what a run wrote: a failed rerun is a failed check, never
the earlier run's files."""
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
import validate  # noqa: E402


@pytest.mark.serial  # runs a subprocess
def test_a_failed_rerun_is_a_failed_check_and_not_the_last_good_run(tmp_path):
    directory = str(tmp_path / "drop_circle")
    os.makedirs(directory)
    with open(os.path.join(directory, "summary.json"), "w") as f:  # an earlier, good run
        json.dump({"end": "completed", "solver": {"name": "krylov"}}, f)
    status = validate.run_case("drop_circle", "krylov", directory, ranks=1, program="false")
    assert status != 0
    assert not os.path.exists(os.path.join(directory, "summary.json"))
    result = validate.evaluate("drop_circle", directory, status)
    assert [ok for *_, ok in result["checks"]] == [False]
    assert result["checks"][0][0] == "run exits with status 0"


def test_a_run_that_stopped_early_fails_its_checks(tmp_path):
    directory = str(tmp_path)
    with open(os.path.join(directory, "summary.json"), "w") as f:
        json.dump({"end": "non-finite max_speed at step 3", "solver": {"name": "local"}}, f)
    result = validate.evaluate("drop_circle", directory, status=1)
    assert "non-finite" in result["checks"][0][1] and not result["checks"][0][3]
