<!-- Smooth blends: a smooth union of a sphere, a capsule and a torus, and a
     smooth difference carving a sphere out of a box. -->
<scene version="3.0.0">
    <default name="resx" value="320"/>
    <default name="resy" value="192"/>
    <default name="spp" value="64"/>
    <integrator type="sdf_path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 1.6, 4.2" target="0, 0.1, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
        </film>
    </sensor>
    <shape type="sdf" id="blend">
        <texture type="sdf_smooth_union">
            <float name="k" value="0.3"/>
            <texture type="sdf_smooth_union">
                <float name="k" value="0.3"/>
                <texture type="sdf_sphere"><float name="radius" value="0.5"/><point name="center" value="-0.9, 0.2, 0"/></texture>
                <texture type="sdf_capsule"><point name="a" value="-0.9, 0.2, 0"/><point name="b" value="-0.2, -0.3, 0.2"/><float name="radius" value="0.15"/></texture>
            </texture>
            <texture type="sdf_torus"><float name="major_radius" value="0.4"/><float name="minor_radius" value="0.12"/><point name="center" value="-0.2, -0.3, 0.2"/></texture>
        </texture>
        <bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.1, 0.4, 0.7"/></bsdf>
    </shape>
    <shape type="sdf" id="carved">
        <texture type="sdf_smooth_difference">
            <float name="k" value="0.15"/>
            <texture type="sdf_box"><vector name="half_extents" value="0.45, 0.45, 0.45"/><point name="center" value="1.0, -0.05, 0"/></texture>
            <texture type="sdf_sphere"><float name="radius" value="0.55"/><point name="center" value="1.0, 0.4, 0.3"/></texture>
        </texture>
        <bsdf type="principled"><rgb name="base_color" value="0.9, 0.6, 0.2"/><float name="roughness" value="0.4"/></bsdf>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="10"/><translate y="-0.5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.55, 0.55"/></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.4, 0.45, 0.5"/></emitter>
    <emitter type="spot"><transform name="to_world"><lookat origin="1, 3, 2" target="0, 0, 0" up="0, 1, 0"/></transform>
        <float name="cutoff_angle" value="35"/><rgb name="intensity" value="25, 25, 25"/></emitter>
</scene>
