"""Process settings for steady latency: the garbage collector out of the live path.

Python's cyclic collector runs after every few hundred allocations, and its full passes walk
every container object the process holds (the web framework, numpy, pydantic's schemas: about
a million). On the live path that showed as pauses of 20–75 ms, at a hundred phones a few a
second, each one holding up every phone's pose. Nearly all of what the live path allocates is
freed by reference counting anyway (messages, arrays, strings), so after start-up the objects
made so far are frozen out of the collector's view and it runs less often.
"""

from __future__ import annotations

import asyncio
import gc
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

# Allocations (net of frees) between young-generation passes; the default is 700.
YOUNG_THRESHOLD = 50_000


def settle_gc() -> None:
    """Call once start-up is done: freeze what exists, collect the young less often."""
    gc.collect()
    gc.freeze()
    _, middle, old = gc.get_threshold()
    gc.set_threshold(YOUNG_THRESHOLD, middle, old)


def event_loop_factory() -> Callable[[], asyncio.AbstractEventLoop] | None:
    """uvloop's event loop when installed (a dependency where it builds: WebSocket I/O costs
    about half as much CPU on it as on asyncio's own loop), else None: asyncio's."""
    try:
        import uvloop
    except ImportError:
        return None
    factory: Callable[[], asyncio.AbstractEventLoop] = uvloop.new_event_loop
    return factory


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run`` on the fastest event loop there is."""
    with asyncio.Runner(loop_factory=event_loop_factory()) as runner:
        return runner.run(main)
