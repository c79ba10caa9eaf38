"""Exact ray queries for integrators and scripts of one's own:
``mi_sdf.ray_intersect``, ``mi_sdf.ray_test``, ``mi_sdf.spawn_ray`` and
``mi_sdf.spawn_ray_to``, over Mitsuba's shapes and ``sdf`` shapes together.

Mitsuba's ``scene.ray_intersect`` sees an sdf shape's proxy mesh (Mitsuba
3.9.1 cannot call Python intersection code); these functions see its exact
surface, through the queries the ``sdf_*`` integrators use
(:mod:`mi_sdf.plugins.scene.user_queries`). On a scene without sdf shapes
they are Mitsuba's own queries.

What they keep: the scene's placement table and the tracer's scene of its
meshes, on the scene's first sdf shape (a ``mi.Scene`` takes no
attributes), made on the first call and again only when the scene's SDF,
mesh or instance parameters change. It holds the scene's shapes (their
node trees, meshes, BSDFs), never the scene; it goes with the shape.
"""

from __future__ import annotations

import mitsuba as mi


def _queries():
    # (The Mitsuba layer is loaded for a variant: imported when one is set.)
    from mi_sdf.plugins.scene import user_queries
    return user_queries


def ray_intersect(scene: mi.Scene, ray: mi.Ray3f, active: mi.Bool | bool = True,
                  coherent: mi.Bool | bool = False, *,
                  ray_flags: mi.RayFlags | int = mi.RayFlags.All) -> mi.SurfaceInteraction3f:
    """The nearest hit of ``ray`` (where ``active``) among the meshes and the
    exact sdf surfaces of ``scene``, as ``scene.ray_intersect(ray,
    ray_flags, coherent, active)`` makes it for Mitsuba's shapes (t = inf
    on a miss). ``coherent``: Embree's hint for rays that travel together
    (camera rays). ``ray_flags`` is passed by name (Mitsuba's order puts
    them second: flags passed as ``active`` are refused).

    An SDF hit's interaction is complete: ``si.shape`` is the sdf shape
    (``si.bsdf()``, ``si.emitter(scene)``, its media through
    ``si.target_medium(d)``), ``uv``, ``dp_du``, ``dp_dv`` in Mitsuba's
    parameterisation of the primitive hit (an sdf sphere's those of
    Mitsuba's ``sphere`` with the same placement, a box's those of its
    ``cube``), the shading frame and ``wi``; ``dn_du``/``dn_dv`` are zero.
    A ray that starts inside an sdf shape whose BSDF does not transmit hits
    it at t = 0 (its inside is never traced), where Mitsuba's shapes are
    hit from inside.

    Derivatives as Mitsuba's shapes attach them, where node parameters or
    the shape's ``to_world`` carry gradients and gradients are not
    suspended: ``t`` and ``p`` move along the ray with the surface (an
    inflating sphere's pole hit comes back by as much: dt/dr = -1), the
    normal with them, and where the ray carries gradients, the hit slides
    on the surface as the ray moves; ``ray_flags`` with
    ``mi.RayFlags.FollowShape``: the point moves with the shape (rigidly
    with its placement, along the normal with the other parameters; an
    instanced copy's as its instance places it) and ``t`` stays; with
    ``mi.RayFlags.DetachShape``: no derivative with respect to the shapes
    (the ray's stay). ``uv`` carries none: the sdf_*
    integrators' textures do not follow a moving surface.
    Without ``UV``, ``dPdUV`` and ``ShadingFrame`` an SDF hit gets only
    ``t``, ``p`` and ``n``.

    Works inside symbolic loops (``dr.while_loop``) and calls, and inside
    ``dr.freeze`` when the scene is an argument of the frozen function and
    was queried once outside it (a frozen function cannot make arrays);
    ``mi_sdf.apps.frozen.freeze`` needs no such call. What a call keeps
    for the next (the scene's placement table and the tracer's scene of
    its meshes, on its first sdf shape) holds the scene's shapes, never
    the scene: nothing outlives the scene but what its shapes do."""
    _refuse_flags_as_mask(active)
    return _queries().ray_intersect(scene, ray, active, coherent, ray_flags)


def _refuse_flags_as_mask(active):
    """Code written for Mitsuba's ``scene.ray_intersect(ray, ray_flags,
    coherent, active)`` would pass its flags as ``active`` (a mask: an int
    of flags would be taken as true or false, and miss)."""
    if isinstance(active, mi.RayFlags) or (isinstance(active, int)
                                            and not isinstance(active, bool)):
        raise TypeError(
            f"mi_sdf.ray_intersect: active={active!r} is not a mask; the order is (scene, ray, "
            "active, coherent, *, ray_flags), not Mitsuba's (ray, ray_flags, coherent, active): "
            "pass ray_flags=... by name")


def ray_test(scene: mi.Scene, ray: mi.Ray3f, active: mi.Bool | bool = True) -> mi.Bool:
    """Does ``ray`` (where ``active``) hit a mesh or an exact sdf surface of
    ``scene`` before ``ray.maxt``? (``scene.ray_test`` for Mitsuba's shapes;
    shadow rays: :func:`spawn_ray_to`.)"""
    return _queries().ray_test(scene, ray, active)


def spawn_ray(scene: mi.Scene, si: mi.SurfaceInteraction3f, d: mi.Vector3f) -> mi.Ray3f:
    """The ray leaving the interaction ``si`` (from :func:`ray_intersect` on
    ``scene``) in direction ``d``, as ``si.spawn_ray(d)``, but off an sdf
    surface by more than the shell in which its tracer reports hits (4x
    its eps, plus Mitsuba's offset). ``si.spawn_ray``'s offset,
    (1 + max|p|)·``mi.math.RayEpsilon`` (9e-5), is smaller than the eps of
    a part some 20 units long near the origin (eps: 4e-6 x its diagonal),
    or than an eps set in the scene: a ray leaving a marched surface
    (method ``hart``, ``relaxed``, ``local``) then hits it again at t = 0.
    (Closed-form hits, ``csg``'s primitives, have no such shell.)"""
    return _queries().spawn_ray(scene, si, d)


def spawn_ray_to(scene: mi.Scene, si: mi.SurfaceInteraction3f,
                 target: mi.Point3f) -> mi.Ray3f:
    """The ray leaving the interaction ``si`` (from :func:`ray_intersect` on
    ``scene``) towards the point ``target``, ending just before it (shadow
    rays for :func:`ray_test`), off an sdf surface as :func:`spawn_ray`'s."""
    return _queries().spawn_ray_to(scene, si, target)
