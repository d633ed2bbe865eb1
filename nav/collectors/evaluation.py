"""The evaluation agent: the paper's fifth agent, which tests the current policy and never adds to replay.

Every ``eval.every_frames`` the learner hands it a snapshot of the deterministic policy; it runs the
scenario's fixed protocol (start pose, the 4 evaluation targets, ``trials_per_target`` each) through
``nav.evaluate.evaluate_policy`` — the same code as ``python -m nav.evaluate`` — in a background
thread, so the learner keeps updating meanwhile.

Why not ``torchrl.collectors.Evaluator``: it resets its env without inputs and reports reward
statistics, while this protocol needs resets to given start poses/targets and per-trial outcomes
(goal / collision / timeout). The snapshot is a private copy of the weights, so a half-finished
optimiser step never leaks into an evaluation.
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable

import torch
from tensordict import TensorDict


class EvalAgent:
    """Runs ``evaluate_policy`` on a private copy of ``policy`` (sync, or in a background thread)."""

    def __init__(self, policy, scenario, trials_per_target: int, seed: int, env_knobs: dict,
                 background: bool = True, on_result: Callable[[dict], None] | None = None, record=None):
        self.policy = copy.deepcopy(policy).to("cpu").eval()
        self.scenario = scenario
        self.trials_per_target = int(trials_per_target)
        self.seed = int(seed)
        self.env_knobs = dict(env_knobs)
        self.background = background
        self.on_result = on_result
        self.record = record  # an rr.RecordingStream: each evaluation draws its paths and lidar there
        self._thread: threading.Thread | None = None
        self._result: dict | None = None
        self._error: BaseException | None = None

    @property
    def pending(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def trigger(self, policy, frames: int) -> bool:
        """Snapshot ``policy``'s weights and evaluate them; returns False if the last one is still running."""
        if self.pending:
            return False
        self._raise_if_failed()
        # copy (not share) the weights: the learner keeps updating its own tensors meanwhile
        TensorDict.from_module(self.policy).data.update_(TensorDict.from_module(policy).data.to("cpu"))
        if self.background:
            self._thread = threading.Thread(target=self._run, args=(frames,), daemon=True, name="nav-eval")
            self._thread.start()
        else:
            self._run(frames)
        return True

    def _run(self, frames: int) -> None:
        from nav.evaluate import evaluate_policy

        try:
            if self.record is not None:  # rerun timelines are thread-local: this only tags this thread's logs
                self.record.set_time("frames", sequence=int(frames))
            with torch.no_grad():
                trials, summary = evaluate_policy(
                    self.policy, self.scenario, trials_per_target=self.trials_per_target, seed=self.seed,
                    record=self.record, **self.env_knobs,
                )
            result = {"frames": frames, "summary": summary, "trials": trials}
            if self.on_result is not None:
                self.on_result(result)
            self._result = result
        except BaseException as e:  # surfaced to the learner on the next trigger/wait
            self._error = e

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError(f"the evaluation agent failed: {type(err).__name__}: {err}") from err

    def wait(self) -> dict | None:
        """Block until the running evaluation (if any) ends; return the latest result."""
        if self._thread is not None:
            self._thread.join()
        self._raise_if_failed()
        return self._result
