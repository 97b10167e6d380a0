"""The policy of the checked chunk loop, in one place for `simulation.simulate`,
`batch.simulate_batch` and the compression of `packing.compression`.

A loop runs a chunk of steps on fixed contact lists, then asks `ChunkPolicy` two questions:

- *Did a particle outrun the skin?* (`outran`: moved more than `skin / 2` from the lists'
  reference positions, so a contact may have been missed.) Then the chunk is redone from its
  saved start on fresh lists, and `redo` says what else changes: nothing when the lists were
  not fresh (`Next.REDO`), half the chunk (`Next.SHORTER`), at one sample a 1.5x wider skin
  (`Next.WIDER`, the caller reallocates its lists), or nothing left to try (`Next.GIVE_UP`).
- *After an accepted chunk, rebuild now?* (`accept`: always with `rebuild_every_chunk`, else
  when the next chunk may carry a particle past `skin / 2`, `may_outrun`.)

The policy only decides; the loop builds the lists (its own `prepare`) in its own order, so
every loop keeps its steps, rebuild points, chunk sizes and results. Capacity overflows are
handled where lists are built (`simulation.prepare`, `batch._prepare`), not here.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

#: how far the skin may widen, a multiple of the first skin (`simulate`, `simulate_batch`)
WIDEST_SKIN = 8.0


class Next(enum.Enum):
    """What to do after a chunk outran the skin (always: redo it from its start)."""

    REDO = "redo on fresh lists"  # the lists were not fresh: that may be all it needs
    SHORTER = "redo on fresh lists, half the chunk"
    WIDER = "redo on fresh lists allocated for the wider skin"
    GIVE_UP = "give up"  # one sample on fresh lists at the widest skin still outruns


def after_outrun(chunk_samples: int, skin: float, max_skin: float):
    """What to do when a chunk on fresh lists let a particle move more than `skin / 2`:
    halve the chunk, or at one sample widen the skin 1.5x (up to `max_skin`).

    **Returns:** `(chunk_samples, skin)`, or None when neither is left (sample more often).
    """
    if chunk_samples > 1:
        return max(1, chunk_samples // 2), skin
    if skin < max_skin:
        return chunk_samples, min(1.5 * skin, max_skin)
    return None


def outrun_message(skin: float, sample_every: int, moved: float, where: str = "") -> str:
    """The error of a run that outruns even one sample at the widest skin."""
    return (f"particles move more than skin/2 = {0.5 * skin:g} m within sample_every = "
            f"{sample_every} steps{where} (largest displacement {moved:.3g} m): sample more "
            "often")


def may_outrun(moved: float, growth: float, skin: float) -> bool:
    """Whether the next chunk may carry a particle past `skin / 2` from the lists: the
    displacement so far plus 1.5x the largest growth seen over one chunk."""
    return moved + 1.5 * growth > 0.5 * skin


@dataclasses.dataclass
class ChunkPolicy:
    """The state of a checked chunk loop: chunk length, skin, and the displacements seen.

    **Arguments:**
    - `chunk_samples`: the chunk length to start with (samples; the compression counts steps).
    - `skin`: the neighbor skin (m) to start with.
    - `max_skin`: the widest skin `redo` may ask for. `simulate` and `simulate_batch` use
      `WIDEST_SKIN * skin` (`ChunkPolicy.widening`); the compression passes `skin`, so it
      halves its chunk down to one step and then gives up, never widening: that is its
      protocol as it has always run (its lists and reports assume one skin).
    - `rebuild_every_chunk`: rebuild after every accepted chunk. The compression does (its
      scaling moves every grain every step); `simulate` does when asked.
    """

    chunk_samples: int
    skin: float
    max_skin: float
    rebuild_every_chunk: bool = False
    moved_before: float = 0.0  # displacement since the build at the start of the chunk
    growth: float = 0.0  # largest displacement growth seen over one chunk

    @classmethod
    def widening(cls, chunk_samples: int, skin: float, rebuild_every_chunk: bool = False):
        """The policy of `simulate` and `simulate_batch`: the skin may widen up to
        `WIDEST_SKIN` times its first value."""
        return cls(chunk_samples, skin, WIDEST_SKIN * skin, rebuild_every_chunk)

    @property
    def limit_sq(self) -> float:
        """The square of the largest displacement a chunk may have, `(skin / 2)^2`."""
        return (0.5 * self.skin) ** 2

    def outran(self, moved_sq) -> bool:
        """Whether a chunk whose largest squared displacement was `moved_sq` outran the
        skin (compared as given: a JAX scalar as a JAX comparison, a float as a float)."""
        moved = np.asarray(moved_sq)  # (on the host: an eager JAX comparison is a program)
        return bool(moved > moved.dtype.type(self.limit_sq))

    def redo(self) -> Next:
        """After `outran`: the caller redoes the chunk on fresh lists; what else changes.

        Only a chunk that started on fresh lists shortens or widens: one that started on
        older lists may just have spent their margin. Updates `chunk_samples` and `skin`.

        **Returns:** a `Next` (never `Next.REDO` on fresh lists).
        """
        if self.moved_before != 0.0:
            self.moved_before = 0.0
            return Next.REDO
        next_try = after_outrun(self.chunk_samples, self.skin, self.max_skin)
        if next_try is None:
            return Next.GIVE_UP
        self.chunk_samples, wider = next_try
        widened = wider > self.skin
        if widened:
            self.skin = wider
        self.moved_before = 0.0
        return Next.WIDER if widened else Next.SHORTER

    def accept(self, moved: float, more: bool = True) -> bool:
        """After an accepted chunk whose largest displacement was `moved` (m): record it,
        and say whether to rebuild the lists before the next chunk (the caller must then
        rebuild them).

        **Arguments:**
        - `moved`: the largest displacement since the lists were built.
        - `more`: whether another chunk follows (no rebuild after the last).

        **Returns:** True to rebuild now.
        """
        self.growth = max(self.growth, moved - self.moved_before)
        self.moved_before = moved
        rebuild = more and (self.rebuild_every_chunk
                            or may_outrun(moved, self.growth, self.skin))
        if rebuild:
            self.moved_before = 0.0
        return rebuild
