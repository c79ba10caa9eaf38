"""An integrator of one's own on mi_sdf's exact ray queries: ambient
occlusion, with the camera hits' depth and shading normal as AOVs,
rendering a CSG part beside a mesh (Mitsuba's ``cube``) on a floor.

It is written as any Python integrator for Mitsuba is (a
``mi.SamplingIntegrator`` registered with ``mi.register_integrator``), but
asks ``mi_sdf.ray_intersect`` and ``mi_sdf.ray_test`` where it would ask
``scene.ray_intersect`` and ``scene.ray_test``, and leaves surfaces by
``mi_sdf.spawn_ray``: Mitsuba's own queries see an sdf shape's proxy mesh.

    .venv/bin/python examples/ambient_occlusion.py             # writes out/ambient_occlusion.png
    .venv/bin/python examples/ambient_occlusion.py --spp 64 --res 256 --exr out/ao.exr

The EXR holds the AO image and the AOV channels (depth.T, normal.X/Y/Z).
"""

import argparse
import os

import drjit as dr
import mitsuba as mi

if mi.variant() is None:  # (a caller's variant stays)
    mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402  (after the variant: registers the sdf plugins)

HERE = os.path.dirname(os.path.abspath(__file__))
#: The image's default place: out/ of the checkout, as ``./run.sh render``'s.
OUTPUT = os.path.normpath(os.path.join(HERE, "..", "out", "ambient_occlusion.png"))


class AmbientOcclusion(mi.SamplingIntegrator):
    r"""
    Ambient occlusion over exact SDFs (:monosp:`ambient_occlusion`)
    ----------------------------------------------------------------

    .. pluginparameters::

     * - shadow_rays
       - |int|
       - Cosine-distributed directions per camera sample. (Default: 4)
     * - distance
       - |float|
       - How far along them occluders count. (Default: 1.0)

    The fraction of ``shadow_rays`` directions from each camera hit that
    reach ``distance`` unoccluded (black where the camera ray escapes), and
    the hit's depth and shading normal as the AOVs ``depth.T`` and
    ``normal.X``, ``normal.Y``, ``normal.Z`` (0 on escape), as Mitsuba's
    ``aov`` and mi_sdf's ``sdf_aov`` name them.
    """

    def __init__(self, props):
        super().__init__(props)
        self.shadow_rays = props.get("shadow_rays", 4)
        self.distance = props.get("distance", 1.0)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        # (Camera rays travel together: Embree's coherent hint.)
        si = mi_sdf.ray_intersect(scene, mi.Ray3f(ray), active, coherent=True)
        valid = si.is_valid()
        seen = mi.Float(0.0)
        for _ in range(self.shadow_rays):
            local = mi.warp.square_to_cosine_hemisphere(sampler.next_2d(valid))
            shadow = mi_sdf.spawn_ray(scene, si, si.to_world(local))
            shadow.maxt = self.distance
            seen += dr.select(valid & ~mi_sdf.ray_test(scene, shadow, valid), 1.0, 0.0)
        ao = seen / self.shadow_rays
        n = si.sh_frame.n
        aovs = [dr.select(valid, x, 0.0) for x in (si.t, n.x, n.y, n.z)]
        return mi.Spectrum(ao), valid, aovs

    def aov_names(self):
        return ["depth.T", "normal.X", "normal.Y", "normal.Z"]

    def to_string(self):
        return f"AmbientOcclusion[shadow_rays={self.shadow_rays}, distance={self.distance}]"


mi.register_integrator("ambient_occlusion", lambda props: AmbientOcclusion(props))


#: The part: a box with a spherical bite and a bore, the bore's rim blended.
PART = mi_sdf.smooth_difference(
    mi_sdf.box((0.5, 0.4, 0.4)) - mi_sdf.sphere(0.45, center=(0.5, 0.4, 0.4)),
    mi_sdf.capped_cylinder(0.15, 1.0), 0.05)


def scene_dict(res=128, spp=16, integrator=None, part=PART):
    """The scene as a dict: ``part`` (an sdf shape) beside Mitsuba's cube on
    a floor, rendered by ``integrator`` (default: ambient occlusion)."""
    T = mi.ScalarTransform4f
    return {
        "type": "scene",
        "integrator": integrator or {"type": "ambient_occlusion"},
        "sensor": {
            "type": "perspective", "fov": 35,
            "to_world": T().look_at(origin=[1.2, 1.8, 3.6], target=[0.3, -0.1, 0],
                                    up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res,
                     "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "part": {**part.to_dict(), "bsdf": {"type": "diffuse"}},
        "cube": {"type": "cube", "to_world": T().translate([1.1, -0.1, 0.1]).scale(0.3)},
        "floor": {"type": "rectangle",
                  "to_world": T().translate([0, -0.4, 0]).rotate([1, 0, 0], -90).scale(4)},
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description="Ambient occlusion of a CSG part beside a "
                                     "mesh, by an integrator on mi_sdf's exact ray queries.")
    parser.add_argument("--res", type=int, default=128,
                        help="image width and height (default: %(default)s)")
    parser.add_argument("--spp", type=int, default=16,
                        help="samples per pixel (default: %(default)s)")
    parser.add_argument("-o", "--output", default=OUTPUT, help="the PNG (default: %(default)s)")
    parser.add_argument("--exr", help="also write the image and its AOVs to this EXR")
    args = parser.parse_args(argv)
    scene = mi.load_dict(scene_dict(args.res, args.spp))
    image = mi.render(scene)
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    mi.util.write_bitmap(args.output, image[..., :3], write_async=False)
    print(f"wrote {os.path.relpath(args.output)}")
    if args.exr:
        # (The film's bitmap names its channels: R, G, B, then the AOVs'.)
        scene.sensors()[0].film().bitmap().write(args.exr)
        print(f"wrote {os.path.relpath(args.exr)}")


if __name__ == "__main__":
    main()
