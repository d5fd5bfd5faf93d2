"""What ran full in a simulator, with the same bits in every backend, and the error that reports it.

Each backend translates its own signals into `Overflow` (`Simulator.overflow_bits_seen`, the per-world
`Simulator.overflow` and `buffer_usage()["overflow_bits"]`); `SimBase.check_overflow` is the one check over them.
A solver stopping at its iteration limit is not an overflow (expected with few iterations) and has no bit.
"""

from __future__ import annotations

import enum


class Overflow(enum.IntFlag):
    """A fixed-size buffer ran full since the simulator was built; each bit says what was lost.

    Attributes:
        CONTACTS: contacts were dropped from the physics, which is wrong. Warp: the contact pool (nconmax x nworld)
            reached its capacity, or its BROADPHASE / NARROWPHASE flags; C: mjWARN_CONTACTFULL (MuJoCo's arena).
        CONSTRAINTS: constraint rows were dropped from the physics, which is wrong. Warp: the peak rows of a world
            reached njmax, or its NEFC / NJMAX_NNZ flags; C: mjWARN_CNSTRFULL (the arena; njmax does not bound C).
        OTHER_BUFFER: another fixed-size collision or solver buffer ran full, so the physics may be wrong.
            Warp: CCD, HFIELD, CONTACT_MATCH, NVMAX, EPA_HORIZON, TACTILE; C: never.
        CONTACT_POOL: the contact pool the env reads (`contact_geom`, `count_contacts`) missed contacts, so
            contact counts are low. Warp: as CONTACTS (the pool is the physics' buffer); C: the float32 mirror of
            the contacts ran full while the C physics kept them.
    """

    NONE = 0
    CONTACTS = 1 << 0
    CONSTRAINTS = 1 << 1
    OTHER_BUFFER = 1 << 2
    CONTACT_POOL = 1 << 3


_CONSEQUENCES = {
    Overflow.CONTACTS: "contacts were dropped from the physics",
    Overflow.CONSTRAINTS: "constraint rows were dropped from the physics",
    Overflow.OTHER_BUFFER: "another collision/solver buffer ran full",
    Overflow.CONTACT_POOL: "the contact pool the env reads missed contacts (contact counts are low)",
}


class ContactBufferOverflow(RuntimeError):
    """The contact or constraint buffers were too small for the scene; the message says what to raise."""


def overflow_error(
    backend: str, bits: Overflow, usage: dict[str, int], nworld: int, nconmax: int, njmax: int, advice: str
) -> ContactBufferOverflow:
    """The error for `bits` (not NONE), with the peak usage (`buffer_usage()`) and what to raise."""
    what = "; ".join(f"{flag.name}: {text}" for flag, text in _CONSEQUENCES.items() if flag & bits)
    per_world = usage["max_contacts_total"] / nworld
    return ContactBufferOverflow(
        f"{backend} ran out of buffer space ({what}): peak contacts {usage['max_contacts_total']} of "
        f"{usage['contact_capacity_total']} ({per_world:.1f}/world, nconmax={nconmax}), peak constraint rows per "
        f"world {usage['max_constraints_per_world']} of njmax={njmax}. {advice} and restart; nothing saved was "
        "touched."
    )
