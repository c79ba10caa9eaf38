"""What mi_sdf's path tracers share before any tracing: their settings,
checked, and the refusal to render parameters with gradients they cannot
compute."""


def path_settings(name, props):
    """(max_depth, rr_depth, hide_emitters) of path tracer ``name``, checked;
    max_depth -1 (unbounded) becomes the largest depth."""
    max_depth, rr_depth = props.get("max_depth", 6), props.get("rr_depth", 5)
    for key, value, low in (("max_depth", max_depth, -1), ("rr_depth", rr_depth, 1)):
        if not isinstance(value, int) or value < low:
            raise ValueError(f"{name}: parameter '{key}' must be an integer >= {low}, "
                             f"got {value!r}")
    return (max_depth if max_depth >= 0 else 2 ** 31 - 1), rr_depth, \
        props.get("hide_emitters", False)


def refuse_gradients(plan, name):
    """Integrator ``name`` computes no derivatives: an SDF whose parameters
    carry gradients is an error, not a silent zero."""
    for shape in plan.sdfs:
        if shape.requires_grad():
            raise ValueError(f"{name}: the parameters of sdf shape '{shape.id()}' have "
                             f"gradients enabled, which {name} does not compute; "
                             f"render with the differentiable 'sdf_prb' integrator")
