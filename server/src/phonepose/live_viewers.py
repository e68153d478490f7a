"""The viewer fan-out's mailbox: what each viewer connection is still to be sent.

The hub posts to a :class:`Viewer` (its phone list, the poses of the phones it watches, and the
corrections and measurements that must not be dropped) and the viewer's pump sends them. Poses
are in the start frame, as the trackers made them (see :mod:`phonepose.live`).
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Any

import orjson
from starlette.websockets import WebSocket

from phonepose.pairing import ViewerSession
from phonepose.tracking import encode

PATH_POINTS_LIMIT = 4000  # path points kept in a slow viewer's mailbox before old ones go
POSES_WAITING_LIMIT = 700  # poses (of ~6 points) kept for a slow viewer before old ones go
EVENTS_LIMIT = 500  # corrections/measurements queued for a stalled viewer before old ones go


class Viewer:
    """A viewer connection with a mailbox: the poses per phone not yet sent, and ordered events.

    Poses are kept encoded, as the tracker made them. When a viewer keeps up, each is sent as
    it is; when it falls behind, the waiting poses of a phone go out as one (the newest, with
    the path and series of all of them, so its plots have no gap), and the oldest go first when
    too many wait: a slow viewer only ever misses old poses, and never slows a phone.
    """

    def __init__(self, socket: WebSocket, session: ViewerSession, *, sees_all: bool) -> None:
        self.socket = socket
        self.session = session
        self.sees_all = sees_all
        self.watching: set[str] = set()  # empty: every phone it may see
        self._poses: dict[str, tuple[str, deque[str]]] = {}  # phone → (trial, poses waiting)
        self._events: deque[str] = deque()
        self._phones: dict[str, Any] | None = None
        self._wake = asyncio.Event()

    def may_see(self, phone_id: str) -> bool:
        return self.sees_all or phone_id in self.session.phones

    def wants(self, phone_id: str) -> bool:
        return self.may_see(phone_id) and (not self.watching or phone_id in self.watching)

    def post_phones(self, message: dict[str, Any]) -> None:
        self._phones = message
        self._wake.set()

    def post_pose(self, phone_id: str, trial_id: str, text: str) -> None:
        """The newest pose of a phone, encoded."""
        waiting = self._poses.get(phone_id)
        if waiting is not None and waiting[0] == trial_id:
            waiting[1].append(text)
        else:  # a new trial's poses replace an old one's
            self._poses[phone_id] = (trial_id, deque([text], maxlen=POSES_WAITING_LIMIT))
        self._wake.set()

    def post_event(self, message: dict[str, Any]) -> None:
        """A message that must arrive, in order, after the poses it revises.

        A message without a ``phone_id`` (a pong) comes after every pose already posted, so a
        viewer's ping tells it when all it was sent before has arrived.
        """
        phone_ids = [message["phone_id"]] if "phone_id" in message else list(self._poses)
        for phone_id in phone_ids:
            text = self._take_pose(phone_id)
            if text is not None:
                self._events.append(text)
        self._events.append(encode(message))
        while len(self._events) > EVENTS_LIMIT:
            self._events.popleft()
        self._wake.set()

    def _take_pose(self, phone_id: str) -> str | None:
        waiting = self._poses.pop(phone_id, None)
        if waiting is None:
            return None
        texts = waiting[1]
        return texts[0] if len(texts) == 1 else _merge_poses(texts)

    async def pump(self) -> None:
        """Send what the mailbox holds until the connection ends."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            if self._phones is not None:
                message, self._phones = self._phones, None
                await self.socket.send_text(encode(message))
            while self._events:
                await self.socket.send_text(self._events.popleft())
            while self._poses:
                text = self._take_pose(next(iter(self._poses)))
                if text is not None:
                    await self.socket.send_text(text)


def _merge_poses(texts: deque[str]) -> str:
    """Waiting poses of one trial as one: the newest, with every path point and series value."""
    poses = [orjson.loads(text) for text in texts]
    newest = poses[-1]
    path = [point for pose in poses for point in pose["path"]][-PATH_POINTS_LIMIT:]
    series = {
        key: [value for pose in poses for value in pose["series"][key]][-PATH_POINTS_LIMIT:]
        for key in newest["series"]
    }
    return encode({**newest, "path": path, "series": series})
