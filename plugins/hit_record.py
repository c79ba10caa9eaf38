"""What the primal pass of a derivative pass found along its paths, so that
the replay that follows it does not search again.

Path replay (Mitsuba's ``prb``) traces every path twice: a primal pass that
estimates the radiance, then the replay, which draws the same random
numbers, meets the same vertices and sends each one's contribution along
the adjoint. Mitsuba's replay asks Embree again. Ours would trace every SDF
again and test every shadow ray against them. Instead, the primal pass
writes down, per path vertex, which SDF placement it hit and at what
distance (or that the hit was a mesh or nothing) and whether its shadow ray
was blocked; the replay rebuilds the SDF hits from that record (re-attached
to the node parameters directly), asks Embree only for the lanes whose
vertex was no SDF's, and traces no shadow ray at all. On the CSG part of
scenes/default.xml, whose ray-CSG tracing is cheap, that saves 6 % of the
reverse pass's instructions per sample (11361 -> 10647: callgrind, the
record off against on, as ``benchmarks/differentiable.py --callgrind``
counts them).

Eight bytes per vertex per sample: a render of 300 k samples at max_depth 6
records 15 MB. Paths longer than ``MAX_RECORDED_VERTICES`` (unbounded
``max_depth``), and renders that would record more than
``MAX_RECORDED_SLOTS`` vertices (2 GiB), are not recorded: their replay
traces again.
"""

import drjit as dr
import mitsuba as mi

#: Longest path (max_depth) whose vertices are recorded.
MAX_RECORDED_VERTICES = 64
#: Most vertex slots (samples x max_depth) one render records: 2 GiB. A
#: larger render (1024² at 64 spp and max_depth 6 is 403 M) is replayed by
#: tracing again, in memory independent of its size; this also keeps the
#: 32-bit slot index from wrapping.
MAX_RECORDED_SLOTS = 2 ** 28
#: The bit of a vertex's code that marks its shadow ray blocked.
BLOCKED = 1 << 31


class HitRecord:
    """Per lane and path vertex (the depth it was found at): the distance
    of its SDF hit and a code, 0 for a mesh or nothing, else the SDF
    placement's index + 1, with ``BLOCKED`` set where the shadow ray of the
    vertex met something."""

    def __init__(self, width, vertices):
        self.vertices = vertices
        self.lane = dr.arange(mi.UInt32, width)
        self.t = dr.zeros(mi.Float, width * vertices)
        self.code = dr.zeros(mi.UInt32, width * vertices)
        # (Made real now: a loop scattering into a literal array would be
        # recorded twice, the first time finding that it must be made.)
        dr.make_opaque(self.t, self.code)

    @staticmethod
    def vertices_of(max_depth, width):
        """How many vertices each of ``width`` paths of ``max_depth``
        records (0: none)."""
        if not 0 < max_depth <= MAX_RECORDED_VERTICES or \
                width * max_depth > MAX_RECORDED_SLOTS:
            return 0
        return max_depth

    def _slot(self, depth):
        return self.lane * self.vertices + depth

    def write(self, depth, hit, blocked, active):
        """The primal pass: vertex ``depth``'s hit and its shadow ray."""
        code = dr.select(hit.sdf_found, hit.sdf_index + 1, 0) | \
            dr.select(blocked, mi.UInt32(BLOCKED), 0)
        slot = self._slot(depth)
        dr.scatter(self.t, hit.sdf_t, slot, active)
        dr.scatter(self.code, code, slot, active)

    def read(self, depth, active):
        """The replay: (SDF found, placement index, distance, shadow ray
        blocked) of vertex ``depth``."""
        slot = self._slot(depth)
        code = dr.gather(mi.UInt32, self.code, slot, active)
        index = code & (BLOCKED - 1)
        found = active & (index > 0)
        return (found, dr.select(found, index - 1, 0),
                dr.gather(mi.Float, self.t, slot, found), (code & BLOCKED) != 0)
