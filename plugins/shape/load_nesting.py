"""Constructors that wait for kernels, kept from nesting without bound while
Mitsuba's loader runs them.

``mi.load_file``/``mi.load_dict`` (``parallel=True``, the default) construct
a scene's objects as tasks of the thread pool that Dr.Jit's kernels run on.
A thread that waits for a kernel (an ``sdf`` shape's constructor does: its
proxy mesh's update reduces the vertices to the bounds) runs other queued
tasks meanwhile, and the loader's tasks are queued ahead of the kernel: the
waiting constructor runs the next shape's constructor, which waits in turn.
With N shapes queued the constructors nest about N / threads deep on one
thread's stack: a thousand shapes on a few threads pass Python's recursion
limit (``RecursionError``), and with that limit raised, the C stack.

:func:`bounded` cuts that chain every :data:`NESTING_LIMIT` levels: the
constructor at that depth runs on a thread of its own, and the waiting one
blocks on it with a plain thread join, which runs no queued task. Each
thread's stack then holds at most NESTING_LIMIT constructors, and a
thousand queued shapes cost a few dozen short-lived threads.
"""

import functools
import threading

#: Constructors nested on one thread before the next one gets a thread of
#: its own (each level holds a few Python frames and the loader's C++ ones).
NESTING_LIMIT = 32

_depth = threading.local()


def bounded(factory):
    """``factory(props)`` (a plugin constructor for ``mi.register_*``), run
    on a fresh thread when this thread already nests NESTING_LIMIT of them."""
    @functools.wraps(factory)
    def construct(props):
        depth = getattr(_depth, "value", 0)
        if depth < NESTING_LIMIT:
            _depth.value = depth + 1
            try:
                return factory(props)
            finally:
                _depth.value = depth
        return _on_own_thread(construct, props)
    return construct


def _on_own_thread(construct, props):
    """``construct(props)`` on a new thread, its exception re-raised here.
    (Mitsuba 3.9's logger and file resolver are global: the new thread
    logs and resolves files as the loader's own do.)"""
    outcome = {}

    def run():
        try:
            outcome["value"] = construct(props)
        except BaseException as e:  # (re-raised on the loader's thread)
            outcome["error"] = e
    thread = threading.Thread(target=run, name="sdf-load")
    thread.start()
    thread.join()
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]
