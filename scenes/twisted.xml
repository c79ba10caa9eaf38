<!-- A twisted box (a distance bound, not an exact SDF: tracing divides by its
     Lipschitz stretch) beside a bent rounded bar. -->
<scene version="3.0.0">
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="spp" value="64"/>
    <integrator type="sdf_path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="38"/>
        <transform name="to_world"><lookat origin="0, 1.5, 4.2" target="0, 0.2, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
        </film>
    </sensor>
    <shape type="sdf" id="twisted">
        <texture type="sdf_twist">
            <float name="rate" value="90"/>
            <texture type="sdf_box"><vector name="half_extents" value="0.3, 0.8, 0.3"/></texture>
            <transform name="to_world"><translate x="-0.7" y="0.3"/></transform>
        </texture>
        <bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.8, 0.5, 0.1"/><float name="alpha" value="0.2"/></bsdf>
    </shape>
    <shape type="sdf" id="bent">
        <texture type="sdf_bend">
            <float name="rate" value="60"/>
            <texture type="sdf_rounded_box"><vector name="half_extents" value="0.7, 0.12, 0.2"/><float name="radius" value="0.05"/></texture>
            <transform name="to_world"><translate x="0.7" y="0.0"/></transform>
        </texture>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.6, 0.3"/></bsdf>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="10"/><translate y="-0.5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.55, 0.55"/></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.5, 0.5, 0.55"/></emitter>
    <emitter type="directional"><vector name="direction" value="0.4, -1, -0.6"/><rgb name="irradiance" value="1.5, 1.4, 1.2"/></emitter>
</scene>
