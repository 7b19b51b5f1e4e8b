"""Each client's own controls under the shared panel ("Your control"): who it is, what
it holds or its last action's answer, the access code when one is set, and per tool
*Take over* / *Release* (the rules are in :mod:`app.web.access`)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import viser

from app.runtime.inputs import InputSlot
from app.web.access import OperatorRoles
from app.web.panel_common import assign, remote_address

WHO_MESSAGE_S = 5.0
"""How long a client's own line shows its last action's answer before what it holds [s]."""


class ClientControls:
    """The per-client folders of every connected client.

    Args:
        server: the viser server.
        slot: where take-over notices go.
        roles: who may move what.
    """

    def __init__(self, server: viser.ViserServer, slot: InputSlot,
                 roles: OperatorRoles) -> None:
        self.server = server
        self.slot = slot
        self.roles = roles
        self._lock = threading.RLock()
        self._said: dict[int, tuple[str, float, tuple[str, ...]]] = {}
        """Per client: its last action's answer, when [s, monotonic] and what it held
        then."""
        self._who_shown: dict[int, str] = {}
        self._clients: dict[int, tuple[viser.ClientHandle, Any, Any, list[Any]]] = {}
        """Per connected client: its handle, its "Your control" folder, its status line
        and its per-tool buttons (rebuilt when the scene's tools change)."""

    def add(self, client: viser.ClientHandle) -> None:
        """This client's own controls: who it is, the access code (when one is set),
        and per tool "Take over" / "Release" (:mod:`app.web.access`)."""
        roles, cid = self.roles, client.client_id
        # Below the shared panel, folded unless a code is needed: the status line and
        # the scene controls stay where a newcomer looks first.
        with client.gui.add_folder("Your control", order=1000.0,
                                   expand_by_default=roles.access_code is not None) as folder:
            who = client.gui.add_markdown(f"You are **client {cid}**" + (
                "; enter the access code to take control." if not roles.authorized(cid)
                else "."))
            if roles.access_code is not None:
                code = client.gui.add_text("Access code", "")
                enter = client.gui.add_button("Enter code")

                @enter.on_click
                async def _(event: viser.GuiEvent[Any]) -> None:
                    ok, message = roles.enter_code(cid, str(code.value),
                                                   remote_address(self.server, cid))
                    assign(code, "")
                    self.say(cid, message)
                    if not ok:
                        print(f"access: client {cid}: {message}", file=sys.stderr, flush=True)

        with self._lock:
            self._clients[cid] = (client, folder, who, [])
            self._build_tool_buttons(cid)

    def remove(self, client: viser.ClientHandle) -> None:
        """Forget a disconnected client's controls."""
        with self._lock:
            self._clients.pop(client.client_id, None)
            self._said.pop(client.client_id, None)
            self._who_shown.pop(client.client_id, None)

    def say(self, cid: int, message: str) -> None:
        """Show ``message`` in client ``cid``'s own line for :data:`WHO_MESSAGE_S`, or
        until what it holds changes, then what it holds (:meth:`refresh`)."""
        held = self._held_by(cid, self.roles.holders())
        with self._lock:
            self._said[cid] = (message, time.monotonic(), held)
        self.refresh(only=cid)

    def _held_by(self, cid: int, holders: Sequence[int | None]) -> tuple[str, ...]:
        return tuple(t for t, h in zip(self.roles.tools, holders, strict=False) if h == cid)

    def refresh(self, only: int | None = None) -> None:
        """Every client's own line: who it is and what it holds now (a take-over by a
        drag, a release, the idle timeout, a scenario switch), or its last action's
        answer for a few seconds."""
        holders = self.roles.holders()
        now = time.monotonic()
        with self._lock:
            entries = [(c, e[2]) for c, e in self._clients.items() if only in (None, c)]
            for cid, who in entries:
                said = self._said.get(cid)
                held = self._held_by(cid, holders)
                refused = self.roles.last_refusal(cid, WHO_MESSAGE_S)
                if said is not None and now - said[1] < WHO_MESSAGE_S and said[2] == held:
                    state = said[0]
                elif refused is not None and refused[0] not in held:
                    state = (f"{refused[0]} is held by client {refused[1]}: your drag did not "
                             f"move it (Take over {refused[0]} takes it)")
                elif not self.roles.authorized(cid):
                    state = "enter the access code to take control"
                else:
                    state = f"you hold {', '.join(held)}" if held else "you hold no tool"
                text = f"You are **client {cid}**: {state}."
                if self._who_shown.get(cid) != text:
                    self._who_shown[cid] = text
                    who.content = text

    def rebuild_tool_buttons(self) -> None:
        """Every client's tool buttons, for the tools of the running scene."""
        with self._lock:
            for cid in list(self._clients):
                self._build_tool_buttons(cid)

    def _build_tool_buttons(self, cid: int) -> None:
        """A client's "Take over <tool>" / "Release <tool>" buttons, one pair per tool of
        the running scene (rebuilt on a scenario switch, whatever its number of arms).
        The caller holds ``_lock``."""
        entry = self._clients.get(cid)
        if entry is None:
            return
        client, folder, who, buttons = entry
        for b in buttons:
            b.remove()
        buttons.clear()
        with folder:
            for tool, name in enumerate(self.roles.tools):
                take = client.gui.add_button(f"Take over {name}")
                free = client.gui.add_button(f"Release {name}")
                take.on_click(self._make_take(tool, cid))
                free.on_click(self._make_release(tool, cid))
                buttons += [take, free]

    def _make_take(self, tool: int, cid: int) -> Callable[[Any], Any]:
        async def on_click(event: viser.GuiEvent[Any]) -> None:
            _, message = self.roles.take_over(tool, cid)
            self.say(cid, message)
            while self.roles.notices:
                self.slot.notify(self.roles.notices.popleft())
        return on_click

    def _make_release(self, tool: int, cid: int) -> Callable[[Any], Any]:
        async def on_click(event: viser.GuiEvent[Any]) -> None:
            name = self.roles.tools[tool] if tool < len(self.roles.tools) else "?"
            done = self.roles.release(tool, cid)
            self.say(cid, f"released {name}" if done else f"you do not hold {name}")
        return on_click
