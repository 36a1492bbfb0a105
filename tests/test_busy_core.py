"""benchmarks/busy_core.py: each setting measured alone, then beside a spinning process."""

from rcp_modules.train import threads
from tests.helpers import load_script

busy_core = load_script("benchmarks/busy_core.py")


def test_the_second_run_of_a_setting_has_a_busy_core_beside_it(monkeypatch, tmp_path):
    seen = []

    def fake_rate(steps, chosen, out_dir):
        seen.append((out_dir.name, threads.busy_cores(threads.usable_cores(), 0.4)))
        return {"steps_per_s": 2.0 if out_dir.name.endswith("alone") else 1.0}

    monkeypatch.setattr(busy_core, "step_rate", fake_rate)
    row = busy_core.measured(10, None, tmp_path, "rule")
    (alone, _), (loaded, busy) = seen
    assert (alone, loaded) == ("rule_alone", "rule_loaded") and busy >= 0.5
    assert row["ratio"] == 0.5
