"""Topology of a restoration case over its sections (buses joined by elements that never switch):
electrical islands per breaker state, which of them are energized, canonical states, and the exact
power-budget screen. No power flow here: these run on every mask entry, so they are kept small.
"""

from __future__ import annotations

import numpy as np

ISLANDS_MEMO = 4096  # states whose islands are remembered (then forgotten at once)


class Topology:
    """Mixed into :class:`marl_restore.grid.circuit.Circuit`, whose section facts it reads
    (``n_sections``, ``_breaker_ends``, ``_tie_ends``, ``der_section``, ``load_section``, ratings)."""

    def islands(self, state) -> list[set[int]]:
        """The sections of each electrical island (closed breakers and the coupling's ties join them)."""
        groups: dict[int, set[int]] = {}
        for section, label in enumerate(self._island_labels(state).tolist()):
            groups.setdefault(label, set()).add(section)
        return list(groups.values())

    def _island_labels(self, state) -> np.ndarray:
        """Island label (its smallest section) per section: a small union-find, called per mask entry."""
        parent = list(range(self.n_sections))

        def find(x: int) -> int:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        links = [ends for ends, closed in zip(self._breaker_ends, state) if closed] + self._tie_ends
        for a, b in links:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        return np.array([find(x) for x in range(self.n_sections)], dtype=np.int64)

    def _energized_islands(self, state) -> tuple[np.ndarray, dict[int, list[int]], dict[int, int]]:
        """Island label per section; per island with a grid-forming DER, its DERs and reference unit
        (the largest grid-forming one). Islands without one stay dead."""
        return self._islands_of(state)[:3]

    def energized_sections(self, state) -> frozenset[int]:
        """Sections in an island with a grid-forming DER."""
        return self._islands_of(state)[3]

    def _islands_of(self, state) -> tuple:
        """``_energized_islands`` and ``energized_sections`` of ``state``, remembered per state (a pure
        function of it; execution and the screens ask for the same states again and again)."""
        key = tuple(int(s) for s in state)
        memo = self.__dict__.setdefault("_islands_memo", {})
        if key not in memo:
            if len(memo) >= ISLANDS_MEMO:
                memo.clear()
            island_of = self._island_labels(key)
            island_of.setflags(write=False)  # shared by every caller of the same state
            members, reference = {}, {}
            for i, k in enumerate(island_of[self.der_section].tolist()):
                members.setdefault(k, []).append(i)
            for k in list(members):
                gfm = [i for i in members[k] if self._gfm[i]]
                if gfm:
                    reference[k] = max(gfm, key=lambda i: (self.der_kva_cap[i], -i))
                else:
                    del members[k]
            live = frozenset(np.flatnonzero(np.isin(island_of, list(members))).tolist())
            memo[key] = (island_of, members, reference, live)
        return memo[key]

    def island_ders(self, state, der: int) -> list[int]:
        """The DERs of the energized island that holds DER ``der`` in ``state`` (empty when it is dead)."""
        island_of, members, _ = self._energized_islands(state)
        return list(members.get(int(island_of[self.der_section[der]]), []))

    def canonical(self, state) -> tuple[int, ...]:
        """The same power flow with every closed breaker outside an energized island shown open.

        A breaker between two dead sections carries nothing; states that differ only there share
        one solve (most flips far from the energized region are such no-ops).
        """
        state = tuple(int(s) for s in state)
        island_of, members, _ = self._energized_islands(state)
        return tuple(int(s and island_of[a] in members) for s, (a, _) in zip(state, self._breaker_ends))

    def over_budget(self, state) -> bool:
        """Exact screen without a power flow: some island's rated load exceeds its DERs' kW.

        With constant-power loads a feasible state serves its rated load, and losses are positive,
        so such a state always violates a DER's kW capacity.
        """
        if self.spec.load_model != "constant_power":
            return False
        island_of, members, _ = self._energized_islands(state)
        if not members:
            return False
        load = np.bincount(island_of[self.load_section], weights=self.load_rated_kw, minlength=self.n_sections)
        cap = np.bincount(island_of[self.der_section], weights=self.der_kw_cap, minlength=self.n_sections)
        live = list(members)
        return bool(np.any(load[live] > cap[live] * (1.0 + self.spec.limits.der_tolerance)))

    def closes_over_budget(self, state, closes) -> np.ndarray:
        """``over_budget`` of ``state`` with each breaker of ``closes`` (open in it) closed, all in one
        pass: each candidate merges the two islands at its breaker's ends, and its islands' loads and
        capacities are the same sequential sums ``over_budget`` takes (bit for bit)."""
        closes = np.asarray(closes, dtype=np.int64)
        if self.spec.load_model != "constant_power" or not closes.size:
            return np.zeros(len(closes), dtype=bool)
        island_of, members, _ = self._energized_islands(state)
        n, k = self.n_sections, len(closes)
        live = np.zeros(n, dtype=bool)
        live[list(members)] = True
        ends = self._breaker_end_array[closes]
        a, b = island_of[ends[:, 0]], island_of[ends[:, 1]]
        low, high = np.minimum(a, b), np.maximum(a, b)
        rows = np.arange(k)
        labels = np.where(island_of[None, :] == high[:, None], low[:, None], island_of[None, :])
        live_k = np.repeat(live[None, :], k, axis=0)
        live_k[rows, high] = False
        live_k[rows, low] = live[a] | live[b]
        offset = (rows * n)[:, None]
        load = np.bincount((labels[:, self.load_section] + offset).ravel(), weights=np.tile(self.load_rated_kw, k),
                           minlength=k * n).reshape(k, n)
        cap = np.bincount((labels[:, self.der_section] + offset).ravel(), weights=np.tile(self.der_kw_cap, k),
                          minlength=k * n).reshape(k, n)
        return np.any(live_k & (load > cap * (1.0 + self.spec.limits.der_tolerance)), axis=1)

