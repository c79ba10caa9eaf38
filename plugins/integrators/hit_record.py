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
vertex was no SDF's, and traces no shadow ray at all: even where ray-CSG
tracing is cheap, reading the record costs less than tracing again.

Where SDF surfaces move, the primal pass also searches the silhouette
bands of camera and bounce rays (and the camera's creases), which the
replay would search otherwise, and writes each vertex that meets one as a
:class:`BandEntry`. Between the two passes, the paths traced from just
inside those silhouettes run in a kernel of their own, one entry per lane
(:meth:`HitRecord.band_entries`), and the replay reads what they brought.
Traced in the replay's loop, each of those paths (a few samples in a
hundred have one) would hold the other lanes of its SIMD packet for its
whole length.

Eight bytes per vertex per sample, 16 with the band entries' indices: a
render of 300 k samples at max_depth 6 records 15 MB (29 MB), and about
130 bytes per entry. Room for two entries at every vertex (its band's and
a second silhouette's further along its ray) is reserved (``dr.empty``):
on the CPU as address space, touched only where written; on a GPU
(``cuda_*`` variants) it is device memory, about 480 MB at that size. Paths longer than
``MAX_RECORDED_VERTICES`` (unbounded ``max_depth``), and renders that
would record more than ``MAX_RECORDED_SLOTS`` vertices (2 GiB), are not
recorded: their replay traces again. Renders of more than
``MAX_BAND_SLOTS`` vertices record no band entries: their replay searches
the bands and traces the paths just inside them in its loop.
"""

import functools
import operator

import drjit as dr
import mitsuba as mi

#: Longest path (max_depth) whose vertices are recorded.
MAX_RECORDED_VERTICES = 64
#: Most vertex slots (samples x max_depth) one render records: 2 GiB. A
#: larger render (1024² at 64 spp and max_depth 6 is 403 M) is replayed by
#: tracing again, in memory independent of its size; this also keeps the
#: 32-bit slot index from wrapping.
MAX_RECORDED_SLOTS = 2 ** 28
#: Most vertex slots whose band entries (:class:`BandEntry`) one render
#: records: 2 GiB of address space reserved, of which only the entries
#: written (a few % of the vertices) are touched.
MAX_BAND_SLOTS = 2 ** 23
#: How many lanes of a wide kernel Dr.Jit's LLVM backend hands to a thread
#: at a time (``jit_llvm_block_size()``).
LLVM_BLOCK = 16384
#: The bit of a vertex's code that marks its shadow ray blocked.
BLOCKED = 1 << 31
#: The bit of a vertex's code that marks it in a band (its entry recorded).
BAND = 1 << 30
#: ... in the band of a second silhouette further along its ray (its second
#: entry recorded).
BAND2 = 1 << 29


class BandEntry:
    """A path vertex whose incoming ray passes next to an SDF silhouette, or
    (at the camera's first hit) next to a set-operation crease: what a
    path traced from just inside it needs (``ray``, the band's ``found``,
    ``index``, ``t``, ``width``, the crease's aim point ``beyond``, the
    vertex's ``depth``, the MIS state of the vertex the ray leaves, the
    lane's random ``seed``)."""
    DRJIT_STRUCT = {
        "ray": mi.Ray3f, "found": mi.Bool, "index": mi.UInt32, "t": mi.Float,
        "width": mi.Float, "beyond": mi.Point3f, "depth": mi.UInt32, "seed": mi.UInt32,
        "prev_si": mi.Interaction3f, "prev_bsdf_pdf": mi.Float, "prev_bsdf_delta": mi.Bool,
    }

    def __init__(self, ray=None, band=None, beyond=None, s=None, seed=None):
        if ray is None:
            return  # (Dr.Jit builds empty instances)
        self.ray, self.beyond, self.depth, self.seed = ray, beyond, s.depth, seed
        self.found, self.index, self.t, self.width = band
        self.prev_si, self.prev_bsdf_pdf = s.prev_si, s.prev_bsdf_pdf
        self.prev_bsdf_delta = s.prev_bsdf_delta

    @property
    def band(self):
        """(found, index, t, width): the band as the silhouette search
        (:meth:`~mi_sdf.plugins.scene.boundary.BoundaryGeometry.silhouette`)
        returns it."""
        return self.found, self.index, self.t, self.width


class HitRecord:
    """Per lane and path vertex (the depth it was found at): the distance
    of its SDF hit and a code, 0 for a mesh or nothing, else the SDF
    placement's index + 1, with ``BLOCKED`` set where the shadow ray of the
    vertex met something, and ``BAND`` where it wrote a band entry
    (``bands``: where SDF surfaces move)."""

    def __init__(self, width, vertices, bands=False):
        self.vertices = vertices
        self.lane = dr.arange(mi.UInt32, width)
        self.t = dr.zeros(mi.Float, width * vertices)
        self.code = dr.zeros(mi.UInt32, width * vertices)
        # (Made real now: a loop scattering into a literal array would be
        # recorded twice, the first time finding that it must be made.)
        dr.make_opaque(self.t, self.code)
        #: Whether the vertices' band entries are recorded too.
        self.bands = bands and width * vertices <= MAX_BAND_SLOTS
        if self.bands:
            # Entries are reserved densely, in the order they come (each
            # vertex's ``entry`` is its index), so that the paths traced from
            # them run in full packets. Room for one per vertex, reserved as
            # address space (``dr.empty``): what is never written is never
            # touched, and is read only where a vertex's code has ``BAND``.
            # The second silhouettes' entries are a list of their own, from
            # ``room`` on, with a count of its own (one count raised twice
            # in a loop body would have to be evaluated in it).
            slots = width * vertices
            self.room = slots
            self.entry = dr.empty(mi.UInt32, 2 * slots)
            self.entries = dr.empty(BandEntry, 2 * slots)
            self.light = dr.empty(mi.Spectrum, 2 * slots)
            self.own = dr.empty(mi.Spectrum, 2 * slots)
            self.counts = (dr.opaque(mi.UInt32, 0, 1), dr.opaque(mi.UInt32, 0, 1))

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

    def write(self, depth, hit, blocked, active, band=0):
        """The primal pass: vertex ``depth``'s hit and its shadow ray (and
        ``band``: the bits ``BAND``, ``BAND2`` of the band entries it
        wrote, :meth:`write_band`)."""
        code = dr.select(hit.sdf_found, hit.sdf_index + 1, 0) | \
            dr.select(blocked, mi.UInt32(BLOCKED), 0) | mi.UInt32(band)
        slot = self._slot(depth)
        dr.scatter(self.t, hit.sdf_t, slot, active)
        dr.scatter(self.code, code, slot, active)

    def read(self, depth, active):
        """The replay: (SDF found, placement index, distance, shadow ray
        blocked) of vertex ``depth``."""
        slot = self._slot(depth)
        code = dr.gather(mi.UInt32, self.code, slot, active)
        index = code & (BAND2 - 1)
        found = active & (index > 0)
        return (found, dr.select(found, index - 1, 0),
                dr.gather(mi.Float, self.t, slot, found), (code & BLOCKED) != 0)

    def write_band(self, depth, entries):
        """The primal pass: vertex ``depth``'s :class:`BandEntry`s, given as
        (entry, where) for its band and for a second silhouette's."""
        # (In one symbolic conditional: only the few packets holding one
        # write, and the arrays written stay unevaluated until the next
        # vertex's.)
        def write(*written):
            for second, (entry, active) in enumerate(written):
                first = self.room if second else 0
                index = dr.scatter_inc(self.counts[second], mi.UInt32(0), active) + first
                dr.scatter(self.entry, index, self._slot(depth) + first, active)
                dr.scatter(self.entries, entry, index, active)
        dr.if_stmt(tuple(entries), functools.reduce(operator.or_, (a for _, a in entries)),
                   write, lambda *written: None, mode="symbolic", label="sdf_prb_band_entry")

    def band_entries(self, trace):
        """Between the primal pass and its replay: ``trace(entry)`` for
        every entry (a path traced from each), and what it returns (the
        radiance, the silhouette's own emission) written into the record for
        :meth:`band_entry`. In a kernel as wide as the render, rounded up to
        whole ``LLVM_BLOCK``s, each lane looping over entries a kernel's
        width apart: its width is then known without reading the count back
        (which would hold the replay's tracing until the primal pass is
        done, and which a frozen function cannot record), and lanes without
        an entry stop at once. Block k of the kernel takes entries k, k +
        blocks, ..., in full SIMD packets: where Dr.Jit hands the threads
        blocks of that size (kernels wider than 2 x threads x LLVM_BLOCK
        lanes) each gets its share; a narrower kernel is split into one
        part per thread, and the entries fall to the first parts."""
        blocks = -(-dr.width(self.lane) // LLVM_BLOCK)
        lane = dr.arange(mi.UInt32, blocks * LLVM_BLOCK)
        # (Both lists in one loop, the second's entries after the first's:
        # the paths are traced by one piece of kernel code.)
        first, second = self.counts

        def body(k):
            index = dr.select(k < first, k, k - first + self.room)
            light, own = trace(dr.gather(BandEntry, self.entries, index))
            dr.scatter(self.light, light, index)
            dr.scatter(self.own, own, index)
            return (k + blocks * LLVM_BLOCK,)
        dr.while_loop(((lane % LLVM_BLOCK) * blocks + lane // LLVM_BLOCK,),
                      lambda k: k < first + second, body, label="sdf_prb_band_entries")
        dr.eval(self.light, self.own)

    def band_at(self, depth, active, second=False):
        """The replay: whether vertex ``depth`` wrote a band entry (its
        ``second``), and its index."""
        bit = BAND2 if second else BAND
        slot = self._slot(depth)
        band = active & ((dr.gather(mi.UInt32, self.code, slot, active) & bit) != 0)
        return band, dr.gather(mi.UInt32, self.entry, slot + (self.room if second else 0), band)

    def band_entry(self, index, active):
        """The replay: (entry ``index``, and the radiance and own emission
        that :meth:`band_entries` wrote for it)."""
        return (dr.gather(BandEntry, self.entries, index, active),
                dr.gather(mi.Spectrum, self.light, index, active),
                dr.gather(mi.Spectrum, self.own, index, active))
