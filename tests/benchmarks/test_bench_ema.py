"""benchmarks/bench_ema.py times the training loop with and without the moving average."""

from tests.benchmarks.helpers import BENCHMARKS, load_script


def test_smoke_run_times_both_loops_and_the_average_of_every_floating_point_tensor(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))  # as when the script runs: it imports bench_train_loop
    result = load_script("bench_ema").main(["--n-blocks", "1", "--steps", "20", "--repeats", "1", "--warmup", "5"])
    assert result["plain_steps_per_s"] > 0 and result["ema_steps_per_s"] > 0
    assert result["ema_over_plain"] == result["ema_steps_per_s"] / result["plain_steps_per_s"]
    # The shipped graph policy: actor, two critics and their targets, the input normaliser.
    assert result["tensors"] > 50 and result["parameters"] > 10_000, result
    assert result["update_ms"] > 0 and result["swap_ms"] > 0
