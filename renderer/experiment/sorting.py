"""Sorting algorithms that choose the next pair of a paired-comparison experiment online.

Every sorter is a pure, deterministic object over a set of stimuli and a seed:

    sorter = make_sorter("guo2016", stimuli, seed)
    while (pair := sorter.next_pair()) is not None:
        left, right = pair               # already in display order (sides randomised)
        sorter.record(left or right)      # the stimulus the observer chose (better quality)
    sorter.ranking()                      # stimulus ids, best first
    sorter.comparisons                    # number of answers recorded

The same seed and the same answers give the same pairs, in the same order and on the same
sides, so a server can rebuild an observer's sorter from the stored answers alone
(:func:`replay`). Randomness comes only from ``random.Random(seed).random()``, the one
part of the module whose sequence Python guarantees across versions.

Algorithms:

``guo2016``
    Guo et al. 2016, section 3.3: within a distortion type, level 1 is assumed better than
    level 2, and so on; the type runs are merged pairwise from the worst end, two types at
    a time, then the lists are merged together (docs/experiment.md gives our reading).
``binary-insertion``
    Insertion sort in which each new stimulus is placed by descending a binary search
    tree over the stimuli sorted so far, kept perfectly balanced (Silverstein & Farrell
    2001; Mantiuk et al. 2012): about log2(k) comparisons to insert into k stimuli.
``full``
    Every pair once, in random order (pilots); the ranking is by number of wins.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Sequence
from dataclasses import dataclass
from typing import Any

SORTS = ("guo2016", "binary-insertion", "full")

Pair = tuple[str, str]
# An algorithm is a generator that yields the pairs it needs judged (unordered: the Sorter
# picks the sides) and is sent back the winner of each; it returns the ranking, best first.
Algorithm = Generator[Pair, str, list[str]]


@dataclass(frozen=True)
class Stimulus:
    """One stimulus of a set; ``type`` and ``level`` are needed by guo2016 only."""

    id: str
    type: str | None = None
    level: int | None = None


class Draws:
    """Uniform draws from ``random.Random(seed).random()`` only: its sequence for a given
    seed is guaranteed across Python versions, unlike ``shuffle`` or ``randrange``, and a
    stored experiment must replay identically after an upgrade."""

    def __init__(self, seed: int) -> None:
        import random

        self._rng = random.Random(seed)

    def below(self, n: int) -> int:
        return min(int(self._rng.random() * n), n - 1)

    def coin(self) -> bool:
        return self._rng.random() < 0.5

    def shuffled(self, items: Sequence[Any]) -> list[Any]:
        out = list(items)
        for i in range(len(out) - 1, 0, -1):   # Fisher-Yates
            j = self.below(i + 1)
            out[i], out[j] = out[j], out[i]
        return out


def _expected_merge(m: int, n: int) -> float:
    """Expected comparisons to merge sorted runs of m and n items when every interleaving is
    equally likely: m + n minus the expected tail left when the other run runs out."""
    if m == 0 or n == 0:
        return 0.0
    return m + n - m / (n + 1) - n / (m + 1)


class Sorter:
    """The common interface; subclasses provide the algorithm generator."""

    name = ""

    def __init__(self, stimuli: Sequence[Stimulus], seed: int) -> None:
        ids = [s.id for s in stimuli]
        if len(ids) < 2:
            raise ValueError("a set needs at least two stimuli")
        if len(set(ids)) != len(ids):
            raise ValueError("stimulus ids must be unique within a set")
        self.stimuli = tuple(stimuli)
        self.seed = int(seed)
        self.comparisons = 0
        self.history: list[str] = []       # the winners recorded, in order
        self._rng = Draws(self.seed)
        self._algorithm = self._run()
        self._pair: Pair | None = None
        self._ranking: list[str] | None = None
        self._advance(None)

    # --- the interface ---

    def next_pair(self) -> Pair | None:
        """The pair to show now as (left, right), or None when the ranking is complete.
        Calling it again before :meth:`record` returns the same pair."""
        return self._pair

    def record(self, winner: str) -> None:
        """The observer chose ``winner`` (one of the current pair) as the better one."""
        if self._pair is None:
            raise ValueError("the ranking is complete; there is no pair to answer")
        if winner not in self._pair:
            raise ValueError(f"{winner!r} is not in the current pair {self._pair}")
        self.comparisons += 1
        self.history.append(winner)
        self._advance(winner)

    def fork(self, winner: str) -> Sorter:
        """A copy of this sorter that has also recorded ``winner`` (this one is unchanged):
        what the next pair would be for either answer, e.g. to preload its clips."""
        copy = type(self)(self.stimuli, self.seed)
        for previous in self.history:
            copy.record(previous)
        copy.record(winner)
        return copy

    def ranking(self) -> list[str]:
        """Stimulus ids, best quality first (only once no pair is left)."""
        if self._ranking is None:
            raise ValueError("the ranking is not complete yet")
        return list(self._ranking)

    @property
    def done(self) -> bool:
        return self._ranking is not None

    def estimated_total(self) -> int:
        """Comparisons so far plus the expected number still to come (for progress bars)."""
        if self.done:
            return self.comparisons
        return self.comparisons + max(1, round(self._expected_remaining()))

    # --- machinery ---

    def _advance(self, winner: str | None) -> None:
        try:
            pair = self._algorithm.send(winner) if winner is not None \
                else next(self._algorithm)
        except StopIteration as stop:
            self._pair = None
            self._ranking = list(stop.value)
            return
        # Sides are drawn after the algorithm's own draws for this step, so a replay with
        # the same answers draws the same numbers in the same order.
        self._pair = (pair[1], pair[0]) if self._rng.coin() else pair

    def _run(self) -> Algorithm:
        raise NotImplementedError

    def _expected_remaining(self) -> float:
        raise NotImplementedError


class Guo2016Sorter(Sorter):
    """Guo et al. 2016, section 3.3 (our reading is in docs/experiment.md).

    Each type's stimuli form a run ordered by level (level 1 = weakest distortion, assumed
    best). The types are put in a random order t1, t2, ...; runs are merged pairwise into
    lists (t1+t2 -> List 1, t3+t4 -> List 2, ...), an odd last type is merged into the last
    list, and then the lists are merged from the last one back to List 1. For five types
    that is the paper's List 1 = Q+J, List 2 = (L+Si)+Su, final = List 2 + List 1.
    Every merge starts from the worst end: the two poorest remaining stimuli are compared,
    the one not selected is the poorest of the merged list, and the selected one meets the
    next stimulus (one level better) of the other run.
    """

    name = "guo2016"

    def __init__(self, stimuli: Sequence[Stimulus], seed: int) -> None:
        runs: dict[str, list[Stimulus]] = {}
        for s in stimuli:
            if s.type is None or s.level is None:
                raise ValueError(f"guo2016 needs a type and a level for every stimulus; "
                                 f"{s.id!r} has none (use binary-insertion for compounds)")
            runs.setdefault(s.type, []).append(s)
        for kind, run in runs.items():
            levels = [s.level for s in run]
            if len(set(levels)) != len(levels):
                raise ValueError(f"guo2016: two stimuli of type {kind!r} have the same level")
        if len(runs) < 2:
            raise ValueError("guo2016 interleaves distortion types and needs at least two "
                             "(a single type is ordered by its levels without any comparison)")
        # Worst first: the merges start from the poorest versions (D4 of each type).
        self._runs = {k: [s.id for s in sorted(r, key=lambda s: -int(s.level or 0))]
                      for k, r in runs.items()}
        self._remaining: tuple[int, int] = (0, 0)
        self._future: list[tuple[int, int]] = []
        self.type_order: tuple[str, ...] = ()   # the random order the types are merged in
        super().__init__(stimuli, seed)

    def _plan(self, types: list[str]) -> list[tuple[Any, Any]]:
        """Merges as (operand, operand) where an operand is a type or a previous merge index."""
        merges: list[tuple[Any, Any]] = []
        lists: list[int] = []
        for i in range(0, len(types) - 1, 2):
            merges.append((("type", types[i]), ("type", types[i + 1])))
            lists.append(len(merges) - 1)
        if len(types) % 2:
            merges.append((("merge", lists[-1]), ("type", types[-1])))
            lists[-1] = len(merges) - 1
        final = lists[-1]
        for index in reversed(lists[:-1]):
            merges.append((("merge", final), ("merge", index)))
            final = len(merges) - 1
        return merges

    def _run(self) -> Algorithm:
        types = self._rng.shuffled(sorted(self._runs))
        self.type_order = tuple(types)
        merges = self._plan(types)
        results: list[list[str]] = []

        def operand(ref: tuple[str, Any]) -> list[str]:
            return list(self._runs[ref[1]]) if ref[0] == "type" else results[ref[1]]

        def size(ref: tuple[str, Any]) -> int:
            if ref[0] == "type":
                return len(self._runs[ref[1]])
            a, b = merges[ref[1]]
            return size(a) + size(b)

        sizes = [(size(a), size(b)) for a, b in merges]
        for index, (first, second) in enumerate(merges):
            self._future = sizes[index + 1:]
            a, b = operand(first), operand(second)
            merged: list[str] = []            # worst first
            i = j = 0
            while i < len(a) and j < len(b):
                self._remaining = (len(a) - i, len(b) - j)
                winner = yield (a[i], b[j])
                if winner == a[i]:
                    merged.append(b[j])
                    j += 1
                else:
                    merged.append(a[i])
                    i += 1
            merged.extend(a[i:])
            merged.extend(b[j:])
            results.append(merged)
        return list(reversed(results[-1]))

    def _expected_remaining(self) -> float:
        return _expected_merge(*self._remaining) + sum(_expected_merge(m, n)
                                                       for m, n in self._future)


def _bisect_cost(lo: int, hi: int, gap: int) -> int:
    """Comparisons the bisection below makes, from interval [lo, hi], to reach ``gap``."""
    cost = 0
    while lo < hi:
        mid = (lo + hi) // 2
        cost += 1
        if gap <= mid:
            hi = mid
        else:
            lo = mid + 1
    return cost


def _expected_bisect(lo: int, hi: int) -> float:
    """Expected comparisons to find one of the hi - lo + 1 gaps, each equally likely."""
    return sum(_bisect_cost(lo, hi, g) for g in range(lo, hi + 1)) / (hi - lo + 1)


class BinaryInsertionSorter(Sorter):
    """Insertion into a balanced binary tree (Mantiuk et al. 2012).

    The stimuli are inserted one at a time in random order. The tree over the k stimuli
    sorted so far is the perfectly balanced one (its root is the median of the current
    order, rebuilt after every insertion), so a new stimulus is compared with the median of
    the interval that can still hold it: ceil(log2(k + 1)) comparisons at most, the
    minimum any binary tree allows.
    """

    name = "binary-insertion"

    def __init__(self, stimuli: Sequence[Stimulus], seed: int) -> None:
        self._state: tuple[int, int, int] = (0, 0, 0)   # (lo, hi, stimuli still to insert)
        super().__init__(stimuli, seed)

    def _run(self) -> Algorithm:
        order = self._rng.shuffled([s.id for s in self.stimuli])
        ranked = [order[0]]                  # best first
        for index, new in enumerate(order[1:], start=1):
            lo, hi = 0, len(ranked)
            while lo < hi:
                self._state = (lo, hi, len(order) - index - 1)
                mid = (lo + hi) // 2
                winner = yield (new, ranked[mid])
                if winner == new:
                    hi = mid
                else:
                    lo = mid + 1
            ranked.insert(lo, new)
        return ranked

    def _expected_remaining(self) -> float:
        lo, hi, left = self._state
        size = len(self.stimuli) - left      # items in the tree once this one is in
        return _expected_bisect(lo, hi) + sum(_expected_bisect(0, k)
                                              for k in range(size, size + left))


class FullSorter(Sorter):
    """Every pair once, in random order; ranked by wins, ties in a random order of the seed."""

    name = "full"

    def _run(self) -> Algorithm:
        ids = [s.id for s in self.stimuli]
        pairs = [(a, b) for i, a in enumerate(ids) for b in ids[i + 1:]]
        pairs = self._rng.shuffled(pairs)
        tiebreak = {sid: k for k, sid in enumerate(self._rng.shuffled(ids))}
        wins = dict.fromkeys(ids, 0)
        for done, pair in enumerate(pairs):
            self._left = len(pairs) - done
            winner = yield pair
            wins[winner] += 1
        return sorted(ids, key=lambda sid: (-wins[sid], tiebreak[sid]))

    def _expected_remaining(self) -> float:
        return float(self._left)


_SORTERS: dict[str, type[Sorter]] = {
    "guo2016": Guo2016Sorter, "binary-insertion": BinaryInsertionSorter, "full": FullSorter}


def make_sorter(sort: str, stimuli: Sequence[Stimulus], seed: int) -> Sorter:
    """A fresh sorter of kind ``sort`` (one of SORTS); ValueError for unusable stimuli."""
    try:
        cls = _SORTERS[sort]
    except KeyError:
        raise ValueError(f"unknown sort {sort!r}; choose from {', '.join(SORTS)}") from None
    return cls(stimuli, seed)


def replay(sort: str, stimuli: Sequence[Stimulus], seed: int,
           answers: Sequence[tuple[str, str, str]]) -> Sorter:
    """The sorter after ``answers`` = [(left, right, winner), ...] in order.

    Each stored pair must be the one the sorter shows at that step: a mismatch means the
    stored data and the algorithm disagree (edited set, other version) and is an error.
    """
    sorter = make_sorter(sort, stimuli, seed)
    for step, (left, right, winner) in enumerate(answers, start=1):
        if sorter.next_pair() != (left, right):
            raise ValueError(f"answer {step}: stored pair ({left}, {right}) is not the pair "
                             f"the {sort} sorter shows ({sorter.next_pair()})")
        sorter.record(winner)
    return sorter


def worst_case(sort: str, stimuli: Sequence[Stimulus]) -> int:
    """Most comparisons the sort can need for these stimuli."""
    n = len(stimuli)
    if sort == "full":
        return n * (n - 1) // 2
    if sort == "binary-insertion":
        return sum(math.ceil(math.log2(k + 1)) for k in range(1, n))
    sorter = make_sorter(sort, stimuli, 0)
    assert isinstance(sorter, Guo2016Sorter)
    return sum(m + n - 1 for m, n in [sorter._remaining, *sorter._future])
