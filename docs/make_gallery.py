"""Render the README's node-reference pictures (one per family) into docs/img.

    .venv/bin/python docs/make_gallery.py
"""

import os

import mitsuba as mi

import mi_sdf

OUT = os.path.join(os.path.dirname(__file__), "img")


def families():
    cyl = mi_sdf.infinite_cylinder(radius=0.2)
    base = mi_sdf.box(half_extents=(0.35, 0.35, 0.35))
    ball = mi_sdf.sphere(radius=0.45)
    return {
        "primitives": [
            mi_sdf.sphere(radius=0.4), mi_sdf.box(half_extents=(0.35, 0.3, 0.3)),
            mi_sdf.rounded_box(half_extents=(0.35, 0.3, 0.3), radius=0.1),
            mi_sdf.torus(major_radius=0.32, minor_radius=0.1).rotate((1, 0, 0), 60),
            mi_sdf.capsule(a=(-0.2, -0.25, 0), b=(0.2, 0.25, 0), radius=0.15),
            mi_sdf.capped_cylinder(radius=0.3, half_height=0.35),
            mi_sdf.capped_cone(half_height=0.35, bottom_radius=0.35, top_radius=0.1),
            mi_sdf.octahedron(size=0.45), mi_sdf.ellipsoid(radii=(0.45, 0.25, 0.3)),
            cyl & mi_sdf.box(half_extents=(0.4, 0.35, 0.4)),
            mi_sdf.sphere(radius=0.4) & mi_sdf.plane(normal=(0.3, 1, 0.2), offset=0.1),
        ],
        "csg": [base | ball.translate((0.2, 0.2, 0.2)), base & ball, base - ball,
                mi_sdf.box(half_extents=(0.4, 0.4, 0.4)) & -mi_sdf.sphere(radius=0.48),
                (base & mi_sdf.sphere(radius=0.47)) - mi_sdf.union(
                    cyl, cyl.rotate((1, 0, 0), 90), cyl.rotate((0, 0, 1), 90))],
        "blends": [mi_sdf.smooth_union(ball.scale(0.7).translate((-0.15, 0, 0)),
                                       base.translate((0.15, 0, 0)), k=0.2),
                   mi_sdf.smooth_intersection(ball, base.scale(1.1), k=0.15),
                   mi_sdf.smooth_difference(base, ball.translate((0.25, 0.25, 0.25)), k=0.15),
                   base.scale(0.8).offset(0.08), mi_sdf.shell(ball, 0.03) &
                   mi_sdf.plane(normal=(0, 0, 1), offset=0.1)],
        "warps": [mi_sdf.twist(mi_sdf.box(half_extents=(0.2, 0.4, 0.12)), rate=150),
                  mi_sdf.bend(mi_sdf.box(half_extents=(0.4, 0.06, 0.12)), rate=120),
                  mi_sdf.elongate(mi_sdf.sphere(radius=0.18), (0.2, 0.1, 0.0)),
                  mi_sdf.repeat(mi_sdf.sphere(radius=0.07), spacing=(0.2, 0.2, 0.2),
                                count=(1, 1, 1)),
                  mi_sdf.sphere(radius=0.3).scale((1.4, 0.6, 1.0))],
    }


def render(nodes, path, spp=48):
    T = mi.ScalarTransform4f
    n = len(nodes)
    scene = {"type": "scene", "integrator": {"type": "sdf_path", "max_depth": 5},
             "sensor": {"type": "perspective", "fov": 9.0, "fov_axis": "y",
                        "to_world": T().look_at(origin=[0, 2.1, 7.0], target=[0, 0, 0],
                                                up=[0, 1, 0]),
                        "film": {"type": "hdrfilm", "width": 110 * n, "height": 110},
                        "sampler": {"type": "independent", "sample_count": spp}},
             "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.55, 0.6]}},
             "sun": {"type": "directional", "direction": [-0.4, -1, -0.5],
                     "irradiance": {"type": "rgb", "value": [2.0, 1.9, 1.7]}}}
    for k, node in enumerate(nodes):
        x = (k - (n - 1) / 2) * 1.1
        scene[f"n{k}"] = {**node.translate((x, 0, 0)).to_dict(),
                          "bsdf": {"type": "roughplastic", "alpha": 0.25,
                                   "diffuse_reflectance": {"type": "rgb",
                                                           "value": [0.75, 0.35, 0.15]}}}
    mi.util.write_bitmap(path, mi.render(mi.load_dict(scene)))


def main():
    import argparse
    argparse.ArgumentParser(description=f"Render README's node-reference pictures and the "
                            f"default scene's into {os.path.relpath(OUT)} (overwriting "
                            f"them).").parse_args()
    mi.set_variant("llvm_ad_rgb")
    os.makedirs(OUT, exist_ok=True)
    default = os.path.join(os.path.dirname(__file__), "..", "scenes", "default.xml")
    mi.util.write_bitmap(os.path.join(OUT, "default.png"), mi.render(mi.load_file(default),
                                                                     spp=128))
    from mi_sdf.apps import cli
    cli.main(["aov", default, "-o", os.path.join(OUT, "default_iterations.png"), "-q",
              "--method", "hart"])
    cli.main(["aov", default, "-o", os.path.join(OUT, "default_iterations_csg.png"), "-q"])
    for name, nodes in families().items():
        path = os.path.join(OUT, f"{name}.png")
        render(nodes, path)
        print("wrote", path)


if __name__ == "__main__":
    main()
