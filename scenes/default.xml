<!-- The classic CSG part: (box ∩ sphere) minus three cylinders, on a floor
     under a sky light and a rectangular area light. Rendered by `./run.sh render`.
     The nodes' ids name their parameters' keys (csg_part.sphere.radius,
     csg_part.bore_x.to_world). -->
<scene version="3.0.0">
    <default name="resx" value="320"/>
    <default name="resy" value="240"/>
    <default name="spp" value="64"/>

    <integrator type="sdf_path">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="3.2, 2.4, 3.6" target="0, -0.1, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
        </film>
    </sensor>

    <shape type="sdf" id="csg_part">
        <texture type="sdf_difference">
            <texture type="sdf_intersection">
                <texture type="sdf_box" id="box"><vector name="half_extents" value="0.75, 0.75, 0.75"/></texture>
                <texture type="sdf_sphere" id="sphere"><float name="radius" value="1.0"/></texture>
            </texture>
            <texture type="sdf_union">
                <texture type="sdf_infinite_cylinder" id="bore_y"><float name="radius" value="0.42"/></texture>
                <texture type="sdf_infinite_cylinder" id="bore_z">
                    <float name="radius" value="0.42"/>
                    <transform name="to_world"><rotate x="1" angle="90"/></transform>
                </texture>
                <texture type="sdf_infinite_cylinder" id="bore_x">
                    <float name="radius" value="0.42"/>
                    <transform name="to_world"><rotate z="1" angle="90"/></transform>
                </texture>
            </texture>
        </texture>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.75, 0.15, 0.1"/>
            <float name="alpha" value="0.15"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="-90"/><scale value="8"/><translate y="-0.75"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>

    <shape type="rectangle" id="key_light">
        <transform name="to_world">
            <rotate x="1" angle="90"/><scale value="1.2"/><translate x="1.5" y="3.5" z="1.0"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="6, 6, 6"/></emitter>
    </shape>

    <emitter type="constant"><rgb name="radiance" value="0.25, 0.3, 0.4"/></emitter>
</scene>
