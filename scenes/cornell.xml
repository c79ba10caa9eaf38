<!-- SDF objects in a Cornell box beside Mitsuba meshes: an SDF sphere, an SDF
     rounded box and a mesh cube, lit by the ceiling area light. -->
<scene version="3.0.0">
    <default name="resx" value="256"/>
    <default name="resy" value="256"/>
    <default name="spp" value="64"/>
    <integrator type="sdf_path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="39.3"/>
        <transform name="to_world"><lookat origin="0, 1, 3.9" target="0, 1, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
        </film>
    </sensor>
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.75, 0.75, 0.75"/></bsdf>
    <shape type="rectangle" id="floor"><transform name="to_world"><rotate x="1" angle="-90"/></transform><ref id="white"/></shape>
    <shape type="rectangle" id="ceiling"><transform name="to_world"><rotate x="1" angle="90"/><translate y="2"/></transform><ref id="white"/></shape>
    <shape type="rectangle" id="back"><transform name="to_world"><translate y="1" z="-1"/></transform><ref id="white"/></shape>
    <shape type="rectangle" id="left"><transform name="to_world"><rotate y="1" angle="90"/><translate x="-1" y="1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.63, 0.065, 0.05"/></bsdf></shape>
    <shape type="rectangle" id="right"><transform name="to_world"><rotate y="1" angle="-90"/><translate x="1" y="1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.14, 0.45, 0.09"/></bsdf></shape>
    <shape type="rectangle" id="light"><transform name="to_world"><scale x="0.23" y="0.19"/><rotate x="1" angle="90"/><translate y="1.99"/></transform>
        <emitter type="area"><rgb name="radiance" value="18.4, 15.6, 8.0"/></emitter></shape>

    <shape type="sdf" id="sdf_sphere">
        <texture type="sdf_sphere"><float name="radius" value="0.3"/><point name="center" value="-0.4, 0.3, 0.3"/></texture>
        <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.1"/></bsdf>
    </shape>
    <shape type="sdf" id="sdf_rounded_box">
        <texture type="sdf_rounded_box">
            <vector name="half_extents" value="0.25, 0.45, 0.25"/><float name="radius" value="0.06"/>
            <transform name="to_world"><rotate y="1" angle="20"/><translate x="0.35" y="0.45" z="-0.3"/></transform>
        </texture>
        <ref id="white"/>
    </shape>
    <shape type="cube" id="mesh_cube">
        <transform name="to_world"><scale value="0.12"/><rotate y="1" angle="-30"/><translate x="0.3" y="0.12" z="0.5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.3, 0.8"/></bsdf>
    </shape>
</scene>
