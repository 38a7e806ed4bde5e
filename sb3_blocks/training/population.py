"""Population averaging: runs trained side by side pull their weights toward the population's
mean every few thousand env steps (as PAPA does, Jolicoeur-Martineau et al. 2023, "PopulAtion
Parameter Averaging").

Why: the mean of the weights of sibling runs (a "soup", :mod:`sb3_blocks.training.averaging`)
built 3-block towers in 0.78-0.80 of fresh starts where each run got ~0.7-0.77, yet a run
trained on from a soup drifted back to its members' level within 40-60k env steps
(BENCHMARKS.md, thirtieth and thirty-first sessions).  Pulling each run toward the mean
while it trains keeps the runs close enough to average and lets each take what the others
learned.

Each run of the population is its own process (on its own core), started with the others'
run folders: ``python -m sb3_blocks.train ... --population RUN_B RUN_C``.  A run reads each
other's newest complete checkpoint (its ``model.zip``, the weights being trained, written
every ``--save-freq`` steps), so what it averages with is up to ``save_freq`` env steps old.
With ``theta`` this run's floating-point policy tensors (actor, critics, target critics,
input normaliser statistics; not the optimisers' moments), ``theta_j`` the others' and ``J``
how many of them have a checkpoint, at every multiple of ``every`` env steps::

    mean  = (theta + sum_j theta_j) / (J + 1)
    theta = (1 - w) * theta + w * mean

``w`` 1 replaces the weights with the mean; with ``J`` 0 (no other run has a checkpoint yet)
nothing changes.  The schedule depends on the step count alone, so a resumed run pulls at the
same steps.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_blocks.training.checkpoint import MODEL_FILE, complete_checkpoints, read_manifest

PathLike = Union[str, Path]


def newest_weights(run_dir: PathLike) -> Optional[Tuple[int, Dict[str, torch.Tensor]]]:
    """``(env steps, policy state_dict)`` of a run's newest complete checkpoint, or ``None``
    when it has none yet.

    :param run_dir: a run folder (``.../sac/NAME_1``, with ``checkpoints/``)
    :raises ValueError: when the checkpoint's model holds no policy weights
    """
    path = next(complete_checkpoints(Path(run_dir)), None)
    if path is None:
        return None
    _, params, _ = load_from_zip_file(path / MODEL_FILE, device="cpu", load_data=False)
    if params is None or "policy" not in params:
        raise ValueError(f"{path / MODEL_FILE} holds no policy weights")
    return int(read_manifest(path, verify=False)["num_timesteps"]), params["policy"]  # type: ignore[return-value]


class PopulationAveraging(BaseCallback):
    """Pull the model's policy toward the mean of its own and the other runs' weights every
    ``every`` env steps (see the module docstring).

    Put it after the callback that writes the run's checkpoints, so that a checkpoint at a
    pull's step holds the weights from before the pull (what the other runs average with);
    a run whose checkpoints do not fall on the pull's step writes one (``before_pull``).

    :param runs: the other runs' folders (each ``.../sac/NAME_1``); this run's own is skipped
    :param every: env steps between pulls (>= 1), at the multiples of ``every``: a multiple of
        the runs' ``save_freq``, so that each run writes a checkpoint at each pull's step
    :param weight: ``w``, the share of the way to the mean, in (0, 1]
    :param wait: seconds a pull waits for every other run to have a checkpoint at its step or
        later (runs side by side reach a step at different times), checking every
        ``poll`` seconds; then it averages with what there is.  0: no wait
    :param own_dir: this run's folder, left out of ``runs`` when listed there
    :param poll: seconds between looks while waiting
    :param before_pull: called at each pull before anything is read, e.g. to write this run's
        checkpoint of the step when its schedule has not (a resumed run's checkpoints fall
        ``save_freq`` after its resume step, not on the multiples), so that the others, waiting
        for it, find it
    :param verbose: 1 prints one line per pull
    :raises ValueError: for no other run, ``every`` < 1, ``weight`` outside (0, 1] or a
        negative ``wait``
    """

    def __init__(
        self,
        runs: Sequence[PathLike],
        every: int = 10_000,
        weight: float = 0.5,
        wait: float = 0.0,
        own_dir: Optional[PathLike] = None,
        poll: float = 5.0,
        before_pull: Optional[Callable[[], Any]] = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        own = None if own_dir is None else Path(own_dir).resolve()
        self.runs: List[Path] = [Path(run) for run in runs if own is None or Path(run).resolve() != own]
        if not self.runs:
            raise ValueError("population averaging needs the folder of at least one other run")
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"population averaging's every must be a positive number of env steps, got {every!r}")
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not 0.0 < weight <= 1.0:
            raise ValueError(f"population averaging's weight must be in (0, 1], got {weight!r}")
        if isinstance(wait, bool) or not isinstance(wait, (int, float)) or wait < 0:
            raise ValueError(f"population averaging's wait must be >= 0 seconds, got {wait!r}")
        self.every = every
        self.weight = float(weight)
        self.wait = float(wait)
        self.poll = poll
        self.before_pull = before_pull
        #: The step of the last pull, or of the training start before the first.
        self.last_pull: Optional[int] = None

    def _on_training_start(self) -> None:
        if self.last_pull is None:  # a new or resumed run: the next multiple of every is the first pull
            self.last_pull = self.num_timesteps

    def _on_step(self) -> bool:
        assert self.last_pull is not None  # set at the training start
        if self.num_timesteps // self.every > self.last_pull // self.every:
            self.pull()
        return True

    def _gather(self, step: int) -> List[Tuple[Path, int, Dict[str, torch.Tensor]]]:
        """The other runs' newest weights, waiting up to ``wait`` seconds for each to reach ``step``."""
        deadline = time.monotonic() + self.wait
        while True:
            found = [(run, newest_weights(run)) for run in self.runs]
            behind = [run for run, weights in found if weights is None or weights[0] < step]
            if not behind or time.monotonic() + self.poll > deadline:
                return [(run, weights[0], weights[1]) for run, weights in found if weights is not None]
            time.sleep(self.poll)

    def pull(self) -> int:
        """Average now; the number of other runs averaged with (0: none had a checkpoint)."""
        self.last_pull = step = int(self.model.num_timesteps)  # (self.num_timesteps is set by on_step only)
        if self.before_pull is not None:
            self.before_pull()
        state = self.model.policy.state_dict()
        names = [name for name, tensor in state.items() if torch.is_floating_point(tensor)]
        total = {name: state[name].to(torch.float64, copy=True) for name in names}
        ages, steps = [], []
        for run, their_step, other in self._gather(step - step % self.every):
            for name in names:
                if name not in other or other[name].shape != state[name].shape:
                    shape = "missing" if name not in other else f"of shape {tuple(other[name].shape)}"
                    raise ValueError(
                        f"population run {run}: {name} is {shape}, this run's {tuple(state[name].shape)}: "
                        "average runs of one policy layout"
                    )
                total[name] += other[name].to(torch.float64)
            ages.append(step - their_step)
            steps.append(their_step)
        if ages:
            with torch.no_grad():
                for name in names:
                    mean = total[name] / (len(ages) + 1)
                    state[name].lerp_(mean.to(state[name].dtype), self.weight)
            self.logger.record("population/mean_age", sum(ages) / len(ages))
        self.logger.record("population/members", len(ages) + 1)
        if self.verbose >= 1:
            what = (
                f"with {len(ages)} other run(s) (their checkpoints at {', '.join(map(str, steps))}), "
                f"weight {self.weight:g}"
                if ages
                else "skipped: no other run has a checkpoint yet"
            )
            print(f"[sb3_blocks.train] step {step}: population averaging {what}", flush=True)
        return len(ages)
