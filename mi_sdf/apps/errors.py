"""Errors of the command line and the sweeps: the checks of their numbers,
Mitsuba's load errors worded as one line, and Ctrl-C.

Every error a user sees is one line that names the file, the node and the
parameter; :func:`explain_error` turns Mitsuba's messages (its source tags,
nested Python tracebacks, several lines) into that line, and
:func:`one_line_error` does the same for any other exception.
"""

import contextlib
import difflib
import os
import re
import signal

import numpy as np

#: Samples per pass: each pass is one kernel launch, and the progress line
#: advances once per pass.
PASS_SPP = 16
#: Pass k of seed S renders with Mitsuba's (32-bit) seed S * PASSES_PER_SEED + k:
#: seeds run from 0 to MAX_SEED, and a render has at most PASSES_PER_SEED
#: passes (MAX_SPP samples per pixel), so no two seeds share a pass's samples.
PASSES_PER_SEED = 2**16
MAX_SEED = 2**32 // PASSES_PER_SEED - 1
MAX_SPP = PASS_SPP * PASSES_PER_SEED


class CLIError(Exception):
    """An error in the command line or a scene: reported in one line, status 2."""


class Interrupt:
    """SIGINT handler: remembers that Ctrl-C was pressed, then raises
    KeyboardInterrupt once (later presses only count, so that clean-up runs).

    Dr.Jit can turn the KeyboardInterrupt into another exception (a
    RuntimeError when it arrives inside a ``drjit.custom`` operation), or it
    can be lost inside a render (Mitsuba's own SIGINT handler cancels the
    render and passes the signal on while the kernels are being traced), so
    the flag, not the exception, says whether the user interrupted: render
    loops check it between passes (:func:`stop_if_interrupted`)."""

    #: The handler :meth:`installed` put in place, if any.
    active = None

    def __init__(self):
        self.hit = False

    def __call__(self, signum, frame):
        first = not self.hit
        self.hit = True
        if first:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self):
        try:
            previous = signal.signal(signal.SIGINT, self)
        except ValueError:  # not the main thread: leave signals alone
            previous = None
        Interrupt.active = self
        try:
            yield self
        finally:
            Interrupt.active = None
            if previous is not None:
                signal.signal(signal.SIGINT, previous)


def stop_if_interrupted():
    """Raise KeyboardInterrupt if Ctrl-C was pressed since the CLI started,
    even when the exception it raised then was lost."""
    if Interrupt.active is not None and Interrupt.active.hit:
        raise KeyboardInterrupt


def check_integer(value, name, low, high=None):
    """``value`` as an int in [low, high], or ValueError naming ``name``."""
    span = f"from {low} to {high}" if high is not None else f">= {low}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
            value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be an integer {span}, got {value!r}")
    return int(value)


def check_seed(seed, name="--seed"):
    """A render's seed: 0 to MAX_SEED, so that its passes' seeds fit Mitsuba's 32 bits."""
    return check_integer(seed, name, 0, MAX_SEED)


def check_spp(spp, name="--spp"):
    """Samples per pixel: 1 to MAX_SPP, as many as one seed's passes hold."""
    return check_integer(spp, name, 1, MAX_SPP)



_TRACEBACK = "Traceback (most recent call last):"
_CPP_TAG = re.compile(r"\[(?:[\w.+-]+:\d+|PluginManager)\]\s*")
_LOCATION = re.compile(r"(?:At|[Ee]rror while loading|While loading|while loading) "
                       r"(.+?) \(line (\d+), col (\d+)\):?\s*")
_PLUGIN = re.compile(r'failed to instantiate (\w+) plugin of type "([^"]+)":\s*')
_NOT_FOUND = re.compile(r'Plugin "([^"]+)" not found')
_UNUSED = re.compile(r"\$(\w+)=")
_PY_ERROR = re.compile(r"^(?:[\w.]+\.)?(?:SceneError|ValueError|TypeError|"
                       r"LLVMNotFoundError|RuntimeError): ")


def _known_plugins():
    """Mitsuba's plugin names (its plugin folder) and the ones mi_sdf registers."""
    import mitsuba
    from mi_sdf.plugins.shape.nodes import TYPE_NAMES
    names = set(TYPE_NAMES) | {"sdf", "sdf_path", "sdf_volpath", "sdf_aov"}
    folder = os.path.join(os.path.dirname(mitsuba.__file__), "plugins")
    with contextlib.suppress(OSError):
        names |= {os.path.splitext(f)[0] for f in os.listdir(folder) if f.endswith(".so")}
    return names


def _is_node_type(name):
    from mi_sdf.plugins.shape.nodes import TYPE_NAMES
    return name in TYPE_NAMES


def _unknown_plugin(kind, name):
    from mi_sdf.plugins.shape.nodes import TYPE_NAMES
    node_types = TYPE_NAMES
    close = None
    if kind == "texture":  # where SDF nodes are written
        if "sdf_" + name in node_types:
            close = ["sdf_" + name]
        else:
            close = difflib.get_close_matches(name, node_types, n=1, cutoff=0.6)
        if close or name.startswith("sdf"):
            hint = f" (did you mean {close[0]}?)" if close else ""
            return (f"unknown node type '{name}'{hint}; valid SDF node types: "
                    f"{', '.join(node_types)}")
    close = difflib.get_close_matches(name, sorted(_known_plugins()), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"unknown {kind + ' ' if kind else ''}plugin '{name}'{hint}"


def _one_line(text):
    """Join a multi-line Mitsuba message ("...:\\n  - float "x": 1") into one line."""
    parts = [line.strip().lstrip("- ").strip() for line in text.splitlines()]
    return " ".join(p for p in parts if p)


class SceneTree:
    """Who contains whom in a parsed scene, to name the node an error is in."""

    def __init__(self, state):
        import mitsuba as mi
        self.state, self.parent, self.at = state, {}, {}
        ref = mi.Properties.Type.ResolvedReference
        nodes = state.nodes
        for i in range(len(nodes)):
            props = nodes[i].props
            for key in props.keys():
                if props.type(key) == ref:
                    self.parent.setdefault(props[key].index(), i)
            with contextlib.suppress(Exception):
                self.at.setdefault(mi.parser.file_location(state, nodes[i]), i)

    def _label(self, index):
        node = self.state.nodes[index]
        kind = str(node.type).split(".")[-1].lower()
        return f"{kind} '{node.props.id()}'"

    def describe(self, file, line, col):
        """(the node itself, e.g. "shape 'ball'", if it has an id, else None;
        the nearest named node that holds it, or None)."""
        import mitsuba as mi
        for location, index in self.at.items():
            m = re.match(r"(.+?) \(line (\d+), col (\d+)\)", location)
            if m and m.group(2, 3) == (line, col) and os.path.abspath(
                    m.group(1)) == os.path.abspath(file):
                break
        else:
            return None, None
        own = self._label(index) if self.state.nodes[index].props.id() else None
        outer = index
        while outer in self.parent:
            outer = self.parent[outer]
            node = self.state.nodes[outer]
            if node.props.id() and node.type != mi.ObjectType.Scene:
                return own, self._label(outer)
        return own, None


def explain_error(error, path, tree=None):
    """Mitsuba's message for a failed load as one line naming file, node and
    parameter: its internal source locations and Python tracebacks removed."""
    text = str(error)
    if _TRACEBACK in text:  # a plugin's Python exception: its message is the last line
        head, tail = text.rsplit(_TRACEBACK, 1)
        lines = [line for line in tail.splitlines() if line.strip() and not line[0].isspace()]
        message = _PY_ERROR.sub("", lines[-1].strip()) if lines else ""
    else:
        head, message = text, None
    head = _CPP_TAG.sub("", head)
    locations = list(_LOCATION.finditer(head))
    where, rest = path, head
    own = outer = None
    if locations:
        loc = locations[-1]
        where = f"{loc.group(1)} (line {loc.group(2)}, col {loc.group(3)})"
        rest = head[loc.end():]
        if tree is not None:
            own, outer = tree.describe(*loc.group(1, 2, 3))
    plugin = _PLUGIN.search(rest)
    if message is None:
        body = rest[plugin.end():] if plugin else rest
        missing = _NOT_FOUND.search(body)
        unused = _UNUSED.findall(body) if "unused parameters" in body else []
        if missing:
            message = _unknown_plugin(plugin.group(1) if plugin else "", missing.group(1))
        elif unused:
            message = (f"-D {', '.join(unused)}: not a parameter of this scene (it uses no "
                       f"{', '.join('$' + u for u in unused)})")
        else:
            message = _one_line(body)
            if plugin:
                kind, name = plugin.groups()
                message = f"{kind} '{name}': {message}"
                if kind == "texture" and _is_node_type("sdf_" + name):
                    message += f" (did you mean sdf_{name}?)"
    context = ""
    if own and own.split(" ", 1)[1] not in message:
        context = f"{own}: "
    elif not own and outer and outer.split(" ", 1)[1] not in message:
        context = f"in {outer}: "
    return f"{where}: {context}{message}"



def one_line_error(error):
    """Any exception as one line: a nested Python traceback's last message,
    Mitsuba's source tags removed, its lines joined (how the CLI reports an
    error it did not word itself; the sweep words its wrapped errors so)."""
    text = str(error).strip()
    if _TRACEBACK in text:
        lines = [line for line in text.rsplit(_TRACEBACK, 1)[1].splitlines()
                 if line.strip() and not line[0].isspace()]
        text = lines[-1] if lines else ""
    text = _one_line(_CPP_TAG.sub("", text))
    return text or type(error).__name__
