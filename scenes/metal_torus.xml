<!-- A rough-metal torus (copper, GGX alpha 0.2) over a diffuse floor, lit by a
     point light and a dim sky. -->
<scene version="3.0.0">
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="spp" value="64"/>
    <integrator type="sdf_path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="0, 2.2, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
        </film>
    </sensor>
    <shape type="sdf" id="torus">
        <texture type="sdf_torus">
            <float name="major_radius" value="0.8"/><float name="minor_radius" value="0.3"/>
            <transform name="to_world"><rotate x="1" angle="60"/></transform>
        </texture>
        <bsdf type="roughconductor"><string name="material" value="Cu"/><float name="alpha" value="0.2"/></bsdf>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="10"/><translate y="-1.1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.55, 0.55"/></bsdf>
    </shape>
    <emitter type="point"><point name="position" value="1.5, 3, 1.5"/><rgb name="intensity" value="20, 20, 20"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="0.2, 0.2, 0.25"/></emitter>
</scene>
