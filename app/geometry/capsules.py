"""The arms' collision capsules placed for coal from the stacked link placements, all
arms in one compiled call (:class:`CapsuleLayout`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from app.geometry.pairs import LINK_INDEX, CollisionPair
from app.model.collision import CapsuleShape


class CapsuleLayout:
    """Every arm's capsules in one list, each with its link (in the layout of
    :func:`link_placements`) and the height of its centre on the link's z axis [m].

    :meth:`place` moves them all from the stacked link placements: two coal calls a
    capsule (~0.4 us) instead of an SE3 product and two conversions (~2.7 us), with
    the same centre ``o + R e_z z_mid`` (the capsule's offset is a translation along
    the link's z).

    ``coal_pairs``: when given, only the capsules of these pairs get their coal
    placement (the others' distances are closed-form, from the link placements:
    :func:`measure_pairs`); with none given, every capsule does.
    """

    def __init__(self, capsules: list[list[CapsuleShape]],
                 coal_pairs: list[CollisionPair] | None = None) -> None:
        self.capsules = [c for caps in capsules for c in caps]
        if coal_pairs is None:
            self._placed = list(range(len(self.capsules)))
        else:
            used = {id(c) for p in coal_pairs for c in (p.capsule_a, p.capsule_b)
                    if c is not None}
            self._placed = [k for k, c in enumerate(self.capsules) if id(c) in used]
        """Indices of the capsules whose coal transform is kept."""
        self.link = np.array([3 * arm + LINK_INDEX[c.spec.frame]
                              for arm, caps in enumerate(capsules) for c in caps],
                             dtype=np.int64)
        self.z_mid_m = np.array([c.offset.translation[2] for c in self.capsules])
        if not all(np.array_equal(c.offset.rotation, np.eye(3))
                   and not c.offset.translation[:2].any() for c in self.capsules):
            raise ValueError("a capsule offset must be a translation along its link's z axis")
        self._R = np.empty((len(self.capsules), 3, 3))
        self._centre = np.empty((len(self.capsules), 3))

    def place(self, R_links: np.ndarray, o_links: np.ndarray) -> None:
        """Move every capsule to its link's placement (``R_links``, ``o_links``)."""
        if not self.capsules:
            return
        _capsule_placements(R_links, o_links, self.link, self.z_mid_m, self._R, self._centre)
        self.place_coal()

    def place_coal(self) -> None:
        """Give the capsules whose coal transform is kept their placements of the last
        :func:`_capsule_placements` (:meth:`place` does both)."""
        for k in self._placed:
            self.place_one(k)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`_capsule_placements`' arrays after the link placements: each capsule's
        link and centre offset [m], and where its rotation and centre [m] are written."""
        return self.link, self.z_mid_m, self._R, self._centre

    def place_one(self, k: int) -> None:
        """Give capsule ``k`` its coal placement of the last :meth:`place` or
        :func:`_capsule_placements` (coal measures one of its pairs next:
        :meth:`~app.geometry.coherence.PairCoherence.measure_rest`)."""
        t = self.capsules[k].transform
        t.setRotation(self._R[k])
        t.setTranslation(self._centre[k])


@njit(cache=True, inline="always")  # inlined by app.control.compiled_cycle
def _capsule_placements(R_links: np.ndarray, o_links: np.ndarray, link: np.ndarray,
                        z_mid_m: np.ndarray, R: np.ndarray, centre: np.ndarray) -> None:
    """Per capsule ``c`` on link ``l``: ``R[c] = R_l``, ``centre[c] = o_l + R_l e_z z_c``."""
    for c in range(link.shape[0]):
        k = link[c]
        for i in range(3):
            for j in range(3):
                R[c, i, j] = R_links[k, i, j]
            centre[c, i] = o_links[k, i] + R_links[k, i, 2] * z_mid_m[c]
