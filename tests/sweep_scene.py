"""The small scene the sweep tests render: an sdf ball with ids on every
object a sweep sets (camera, ball, its BSDF, the sky)."""

import OpenEXR

SCENE = '''<scene version="3.0.0">
  <default name="radius" value="0.6"/>
  <default name="colour" value="0.7, 0.4, 0.2"/>
  <default name="res" value="8"/>
  <integrator type="sdf_path"><integer name="max_depth" value="3"/></integrator>
  <sensor type="perspective" id="camera">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/></film>
    <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
  </sensor>
  <shape type="sdf" id="ball">
    <texture type="sdf_sphere"><float name="radius" value="$radius"/></texture>
    <bsdf type="diffuse"><rgb name="reflectance" value="$colour"/></bsdf>
  </shape>
  <shape type="rectangle" id="floor">
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="4"/><translate y="-1"/></transform>
  </shape>
  <emitter type="constant" id="sky"><rgb name="radiance" value="1, 1, 1"/></emitter>
</scene>
'''


def write_scene(folder, name="ball.xml"):
    path = folder / name
    path.write_text(SCENE)
    return path


def exr(path):
    with OpenEXR.File(str(path)) as f:  # readable by the OpenEXR library itself
        return f.channels()["RGB"].pixels


def tree(folder):
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []
