"""Which trial an observer sees next: practice trials, catch trials and the sorter's own
trials, decided from the observer's seed and stored answers alone.

- **Practice** (``practice_trials`` per observer, before the first set): the reference
  against one of the strongest distortions of the observer's first set, with feedback.
- **Catch** (``catch_trials`` per set): the same kind of pair, with a known answer (the
  reference is the clip most similar to the reference), inserted among the set's trials.
- **Main**: the sorter's pairs (renderer.experiment.sorting).

Practice and catch trials draw from random streams of their own (seeded by the observer's
seed and a label no set name can take), and only main answers are replayed into the
sorter, so the main trials' pairs, their order and their sides are exactly those the same
observer would see without them; catch trials never enter the sorter or the rankings.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass

from renderer.experiment.config import REFERENCE, ExperimentSet
from renderer.experiment.sorting import Draws, Sorter

KINDS = ("main", "practice", "catch")


@dataclass(frozen=True)
class Trial:
    """One trial to show: its kind, its set and the stimulus ids on each side
    (``REFERENCE`` for the reference clip shown as a side)."""

    kind: str
    set: ExperimentSet
    left: str
    right: str

    def correct(self, winner: str) -> bool | None:
        """Whether the choice was the known answer (practice and catch trials only)."""
        return None if self.kind == "main" else winner == REFERENCE


def stream_seed(observer_seed: int, label: str) -> int:
    # "#" is not allowed in set names, so these streams never coincide with a set's seed
    # (store.set_seed: sha256 of "seed:set name").
    digest = hashlib.sha256(f"{observer_seed}:#{label}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


def _known_pair(draws: Draws, exp_set: ExperimentSet) -> tuple[str, str]:
    strongest = exp_set.strongest()
    stimulus = strongest[draws.below(len(strongest))]
    return (REFERENCE, stimulus) if draws.coin() else (stimulus, REFERENCE)


def practice_trial(observer_seed: int, exp_set: ExperimentSet, index: int) -> Trial:
    """The observer's practice trial ``index`` (0 = first), on their first set."""
    draws = Draws(stream_seed(observer_seed, f"practice:{index}"))
    return Trial("practice", exp_set, *_known_pair(draws, exp_set))


def catch_trial(observer_seed: int, exp_set: ExperimentSet, index: int) -> Trial:
    draws = Draws(stream_seed(observer_seed, f"catch:{exp_set.name}:{index}"))
    return Trial("catch", exp_set, *_known_pair(draws, exp_set))


def catch_slots(observer_seed: int, exp_set: ExperimentSet, count: int,
                expected: int) -> list[int]:
    """Where the set's catch trials go: ``count`` distinct positions (0 = before the
    set's first trial) drawn uniformly among the expected trials of the set plus the catch
    trials. The sorter's real count is known only at its end; a catch trial whose position
    lies beyond it comes right after the set's last trial."""
    if count == 0:
        return []
    draws = Draws(stream_seed(observer_seed, f"catch-slots:{exp_set.name}"))
    return sorted(draws.shuffled(range(expected + count))[:count])


@dataclass
class SetProgress:
    """An observer's progress through one set: the sorter replayed from their main
    answers, and the catch trials answered among the ``catch_total`` the set has."""

    observer_seed: int
    exp_set: ExperimentSet
    sorter: Sorter
    catch_done: int
    catch_total: int
    slots: list[int]

    def next_trial(self) -> Trial | None:
        """The set's next trial, or None once the sorter and the catch trials are done."""
        c = self.catch_done
        if c < self.catch_total and (self.sorter.done or
                                     self.sorter.comparisons + c >= self.slots[c]):
            return catch_trial(self.observer_seed, self.exp_set, c)
        pair = self.sorter.next_pair()
        if pair is None:
            return None
        return Trial("main", self.exp_set, *pair)

    @property
    def complete(self) -> bool:
        return self.sorter.done and self.catch_done >= self.catch_total

    def remaining(self) -> int:
        """Expected trials still to come in the set."""
        expected = self.sorter.estimated_total() - self.sorter.comparisons
        return expected + max(self.catch_total - self.catch_done, 0)

    def record(self, trial: Trial, winner: str) -> None:
        """The observer answered ``trial`` (this set's next trial) choosing ``winner``."""
        if trial.kind == "main":
            self.sorter.record(winner)
        else:
            self.catch_done += 1

    def after(self, trial: Trial, winner: str) -> SetProgress:
        """A copy that has also recorded the answer (this one is unchanged)."""
        other = copy.copy(self)
        if trial.kind == "main":
            other.sorter = self.sorter.fork(winner)
        else:
            other.catch_done += 1
        return other
