<!-- A glass CSG object (a rounded box minus a sphere, cut by a plane) under a
     constant sky, on a floor: refraction traces the inside of the SDF. -->
<scene version="3.0.0">
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="spp" value="64"/>
    <integrator type="sdf_path"><integer name="max_depth" value="12"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="2.8, 2.0, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
        </film>
    </sensor>
    <shape type="sdf" id="glass">
        <texture type="sdf_intersection">
            <texture type="sdf_difference">
                <texture type="sdf_rounded_box"><vector name="half_extents" value="0.7, 0.7, 0.7"/><float name="radius" value="0.1"/></texture>
                <texture type="sdf_sphere"><float name="radius" value="0.55"/><point name="center" value="0.35, 0.35, 0.35"/></texture>
            </texture>
            <texture type="sdf_plane"><vector name="normal" value="1, 1, -1"/><float name="offset" value="0.6"/></texture>
        </texture>
        <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="10"/><translate y="-0.7"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.55, 0.55"/></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="1.0, 1.0, 1.0"/></emitter>
    <emitter type="directional"><vector name="direction" value="-0.3, -1, -0.5"/><rgb name="irradiance" value="2, 1.8, 1.5"/></emitter>
</scene>
