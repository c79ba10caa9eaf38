"""Per-lane calls of per-shape code: each lane runs the code of the SDF
shape its placement places, or of that shape's group (:mod:`.groups`).
Every per-shape call of the scene's queries (:mod:`.queries`) and of the
gradients' boundary geometry (:mod:`.boundary`) goes through
:class:`ShapeDispatch`.

Targets follow ``dr.switch``'s convention: a target is called with the
call's arguments, the lanes' mask last (a group's target also gets each
lane's member index before the mask)."""

import contextlib

import drjit as dr
import mitsuba as mi


class ShapeDispatch:
    """The dispatch over the distinct SDF shapes of ``plan`` (one branch per
    shape, not per placement: 1000 copies of a part are one branch), or,
    where ``grouped`` (:meth:`~.placements.PlacementTable.groups`: the
    groups, and each placement's group and member index), over the groups."""

    def __init__(self, plan, grouped=None):
        self.count = len(plan.sdfs)
        self.shape_of = plan.table.shape_of if plan.placements else None
        #: (groups, group of each placement, member index of each placement), or None.
        self.groups = grouped
        self._unrolled = False

    @contextlib.contextmanager
    def unrolled(self, on=True):
        """Meanwhile (where ``on``), calls whose targets read parameters with
        gradients loop over the shapes, each lane keeping its own shape's
        result, instead of one ``dr.switch``. Forward-mode AD cannot go
        through a ``dr.switch`` whose targets read parameters with
        gradients inside a symbolic loop (Dr.Jit: "forward-propagate
        derivatives across edge ... outside of the current
        dr.isolate_grad() scope"); reverse mode can. The loop costs every
        lane every shape's code."""
        was, self._unrolled = self._unrolled, bool(on)
        try:
            yield
        finally:
            self._unrolled = was

    def by_shape(self, shape, targets, *args, attached=True):
        """``targets[shape](*args)`` per lane (``args`` ends with the lanes'
        mask): directly for one target, else one ``dr.switch``, each lane
        running only its own target's code, or, for ``attached`` targets
        (which may read parameters with gradients) while :meth:`unrolled`,
        every target in turn."""
        if len(targets) == 1:
            return targets[0](*args)
        if not (attached and self._unrolled):
            return dr.switch(shape, targets, *args)
        out = None
        for k, target in enumerate(targets):
            mine = target(*args)
            out = mine if out is None else dr.select(shape == k, mine, out)
        return out

    def by_placement(self, index, shape_target, group_target, *args, active, attached=True):
        """The code of the shape that placement ``index`` places, per lane
        (``active``): ``shape_target(k)(*args, active)`` for distinct shape
        ``k``, or, where shapes are grouped, ``group_target(group)(*args,
        member, active)`` with each lane's member index in its group."""
        if self.groups is not None:
            groups, group_of, member_of = self.groups
            member = dr.gather(mi.UInt32, member_of, index, active)
            group = dr.gather(mi.UInt32, group_of, index, active) if len(groups) > 1 else None
            return self.by_shape(group, [group_target(g) for g in groups], *args, member,
                                 active, attached=attached)
        shape = dr.gather(mi.UInt32, self.shape_of, index, active) if self.count > 1 else None
        return self.by_shape(shape, [shape_target(k) for k in range(self.count)], *args,
                             active, attached=attached)
