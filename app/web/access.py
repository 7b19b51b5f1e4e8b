"""Who may move the robot: one operator per tool, viewers, and an access code.

The rules (README, "Who may move the robot"):

* **One operator per tool.** The first client that moves a free tool's target
  takes that tool and holds it until it releases it, disconnects or stays idle for
  ``idle_timeout_s``.  Updates from any other client for a held tool are ignored
  (and counted); taking a held tool over needs an explicit :meth:`take_over`,
  which the holder is told about.
* **Shared inputs** (obstacles, live settings, scenario switching, play/pause) may
  be changed by any client that may control at all.  A scenario switch releases
  every tool.
* **Access code.** When one is set (always when the server binds anything other
  than loopback), a client may control nothing before it entered the code; a
  viewer needs none.  Wrong codes are limited per remote address, not per
  connection (reconnecting starts nothing afresh): :data:`CODE_ATTEMPTS` within
  :data:`CODE_WINDOW_S`, then that address is locked out for
  :data:`LOCKOUT_BASE_S`, doubling with every further lock-out up to
  :data:`LOCKOUT_MAX_S`.  All addresses together get :data:`GLOBAL_ATTEMPTS` per
  :data:`CODE_WINDOW_S`, then code entry is closed for everyone for
  :data:`GLOBAL_LOCKOUT_S` (logged; a client that already entered the code keeps
  control).  During a lock-out even the right code is refused.  A generated code
  has :data:`CODE_LENGTH` characters of a 32-letter alphabet (40 bits): at the
  global limit, guessing it takes ~3e4 years on average.

This module holds only the policy (no UI): the web front end asks it before
storing an input, the wire rules therefore hold for a raw protocol client too.
One lock guards it: viser runs callbacks on its event loop and in a thread pool.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

IDLE_TIMEOUT_S = 10.0
"""A holder that sent nothing for this long loses its tool [s]."""
CODE_ATTEMPTS = 5
"""Wrong access codes allowed per remote address within :data:`CODE_WINDOW_S`."""
CODE_WINDOW_S = 60.0
"""Window of the access-code rate limits [s]."""
LOCKOUT_BASE_S = 60.0
"""An address's first lock-out [s]; each further one doubles it."""
LOCKOUT_MAX_S = 3600.0
"""The longest lock-out of one address [s]."""
GLOBAL_ATTEMPTS = 30
"""Wrong codes from all addresses together within :data:`CODE_WINDOW_S` before code
entry closes for everyone."""
GLOBAL_LOCKOUT_S = 60.0
"""How long code entry stays closed for everyone after the global limit [s]."""
CODE_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"
"""Generated codes' letters: 32, none that reads as another (no 0/O, 1/I)."""
CODE_LENGTH = 8
"""Letters of a generated code (5 bits each)."""


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` serves this machine only (``localhost``, 127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_access_code() -> str:
    """A random access code of :data:`CODE_LENGTH` letters of :data:`CODE_ALPHABET`,
    shown as two groups of four (``K7QX-M3PA``); the dash and case are optional
    when it is entered."""
    letters = "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))
    return f"{letters[:4]}-{letters[4:]}"


def _canonical_code(code: str) -> str:
    """A code as compared: no surrounding space, no dashes or inner spaces, upper case."""
    return "".join(str(code).split()).replace("-", "").upper()


@dataclass
class _Limit:
    """Wrong-code record of one remote address."""

    tries: deque[float] = field(default_factory=deque)
    lockouts: int = 0
    locked_until: float = 0.0


ACCESS_CODE_ENV = "HQP_ACCESS_CODE"
"""Environment variable that sets the access code (also on loopback)."""


def access_code_for(host: str, from_env: str | None) -> str | None:
    """The access code the server uses when binding ``host``.

    ``from_env`` (``$HQP_ACCESS_CODE``) wins when set and not empty; otherwise a
    loopback bind has none and any other bind gets a fresh random one.
    """
    if from_env:
        return from_env.strip()
    return None if is_loopback(host) else new_access_code()


@dataclass
class _Hold:
    client: int
    last_s: float


@dataclass
class OperatorRoles:
    """The policy for ``tools`` (arm names, in arm order).

    Args:
        tools: one name per tool.
        access_code: the code a client must enter before it may control;
            ``None``: every client may (loopback default).
        idle_timeout_s: see :data:`IDLE_TIMEOUT_S`.
        clock: monotonic clock [s] (injectable for tests).
    """

    tools: list[str]
    access_code: str | None = None
    idle_timeout_s: float = IDLE_TIMEOUT_S
    clock: Callable[[], float] = time.monotonic
    ignored: list[int] = field(default_factory=list)
    """Per tool: updates ignored because another client held it."""
    refused: int = 0
    """Inputs refused because the client had not entered the access code."""
    wrong_codes: int = 0
    """Wrong access codes entered (all clients; not those refused by a lock-out)."""
    code_entries: int = 0
    """Codes entered (all clients, right, wrong or refused by a lock-out)."""
    notices: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    """Messages for the clients concerned (take-overs, locks), newest last."""

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._holds: list[_Hold | None] = [None] * len(self.tools)
        self._authorized: set[int] = set()
        self._limits: dict[str, _Limit] = {}
        self._refusals: dict[int, tuple[int, int, float]] = {}
        self._global: deque[float] = deque()
        self._global_locked_until = 0.0
        self.ignored = [0] * len(self.tools)

    def reset(self, tools: list[str]) -> None:
        """A new scene with these tools: every tool free (authorizations stay)."""
        with self._lock:
            self.tools = list(tools)
            self._holds = [None] * len(self.tools)
            self.ignored = [0] * len(self.tools)

    # ----------------------------------------------------------- access code
    def authorized(self, client: int | None) -> bool:
        """Whether ``client`` may control (always, without an access code)."""
        if client is None:
            return False
        return self.access_code is None or client in self._authorized

    def enter_code(self, client: int, code: str, address: str = "unknown") -> tuple[bool, str]:
        """Check ``code`` for ``client``, connected from ``address`` (its remote IP;
        every connection from one address shares its limit).

        Returns:
            (accepted, message for that client).
        """
        now = self.clock()
        with self._lock:
            self.code_entries += 1
            if self.access_code is None or client in self._authorized:
                return True, "control enabled"
            if now < self._global_locked_until:
                wait = self._global_locked_until - now
                return False, (f"code entry is closed for everyone for {wait:.0f} s "
                               f"(too many wrong codes)")
            limit = self._limits.setdefault(address, _Limit())
            if now < limit.locked_until:
                return False, (f"too many wrong codes from your address: try again in "
                               f"{limit.locked_until - now:.0f} s")
            if hmac.compare_digest(_canonical_code(code), _canonical_code(self.access_code)):
                self._authorized.add(client)
                return True, "control enabled"
            self.wrong_codes += 1
            for tries in (limit.tries, self._global):
                while tries and now - tries[0] > CODE_WINDOW_S:
                    tries.popleft()
                tries.append(now)
            if len(self._global) >= GLOBAL_ATTEMPTS:
                self._global.clear()
                self._global_locked_until = now + GLOBAL_LOCKOUT_S
                self.notices.append(f"code entry closed for everyone for "
                                    f"{GLOBAL_LOCKOUT_S:.0f} s: {GLOBAL_ATTEMPTS} wrong codes "
                                    f"within {CODE_WINDOW_S:.0f} s")
                self._log(self.notices[-1])
            if len(limit.tries) >= CODE_ATTEMPTS:
                limit.tries.clear()
                limit.lockouts += 1
                lock = min(LOCKOUT_BASE_S * 2.0 ** (limit.lockouts - 1), LOCKOUT_MAX_S)
                limit.locked_until = now + lock
                self._log(f"address {address} locked out for {lock:.0f} s "
                          f"(lock-out {limit.lockouts})")
                return False, f"wrong access code; too many: try again in {lock:.0f} s"
            return False, f"wrong access code ({CODE_ATTEMPTS - len(limit.tries)} tries left)"

    @staticmethod
    def _log(text: str) -> None:
        print(f"access: {text}", file=sys.stderr, flush=True)

    # ----------------------------------------------------------- tools
    def _holder(self, tool: int, now: float) -> _Hold | None:
        hold = self._holds[tool]
        if hold is not None and now - hold.last_s > self.idle_timeout_s:
            self._holds[tool] = hold = None
        return hold

    def may_move_tool(self, tool: int, client: int | None) -> bool:
        """An update of ``tool``'s target (or grasp) from ``client``: allowed?

        A free tool is taken by ``client``; its own holder is allowed (and its idle
        clock restarts); anyone else is refused and counted in :attr:`ignored`.
        """
        if not self.authorized(client):
            self.refused += 1
            return False
        assert client is not None
        now = self.clock()
        with self._lock:
            if not 0 <= tool < len(self._holds):
                return False
            hold = self._holder(tool, now)
            if hold is None:
                self._holds[tool] = _Hold(client, now)
                return True
            if hold.client == client:
                hold.last_s = now
                return True
            self.ignored[tool] += 1
            self._refusals[client] = (tool, hold.client, now)
            return False

    def may_move_shared(self, client: int | None) -> bool:
        """Obstacles, settings, scenario switching, play/pause: any authorized client."""
        if self.authorized(client):
            return True
        self.refused += 1
        return False

    def take_over(self, tool: int, client: int) -> tuple[bool, str]:
        """``client`` takes ``tool`` explicitly; the previous holder is told."""
        if not self.authorized(client):
            self.refused += 1
            return False, "enter the access code first"
        now = self.clock()
        with self._lock:
            if not 0 <= tool < len(self._holds):
                return False, "no such tool in this scene"
            hold = self._holder(tool, now)
            self._holds[tool] = _Hold(client, now)
        name = self.tools[tool]
        if hold is not None and hold.client != client:
            self.notices.append(f"{name} taken over by client {client} from client {hold.client}")
        return True, f"you hold {name}"

    def release(self, tool: int, client: int) -> bool:
        """``client`` lets ``tool`` go (only its holder can)."""
        with self._lock:
            hold = self._holds[tool] if 0 <= tool < len(self._holds) else None
            if hold is None or hold.client != client:
                return False
            self._holds[tool] = None
            return True

    def last_refusal(self, client: int, within_s: float) -> tuple[str, int] | None:
        """The tool ``client`` last tried to move while another client held it, and
        that holder, if it was within ``within_s`` [s]."""
        with self._lock:
            got = self._refusals.get(client)
        if got is None or self.clock() - got[2] > within_s or got[0] >= len(self.tools):
            return None
        return self.tools[got[0]], got[1]

    def disconnect(self, client: int) -> None:
        """``client`` left: its tools are free, its authorization is gone."""
        with self._lock:
            self._holds = [None if h is not None and h.client == client else h
                           for h in self._holds]
            self._authorized.discard(client)
            self._refusals.pop(client, None)

    def release_all(self) -> None:
        """Every tool free (a scenario switch)."""
        with self._lock:
            self._holds = [None] * len(self.tools)

    def holders(self) -> list[int | None]:
        """The client holding each tool (``None``: free)."""
        now = self.clock()
        with self._lock:
            return [None if (h := self._holder(t, now)) is None else h.client
                    for t in range(len(self.tools))]

    def describe(self) -> str:
        """One line for the panel: who holds what."""
        parts = [f"{name}: {'free' if c is None else f'client {c}'}"
                 for name, c in zip(self.tools, self.holders(), strict=True)]
        return "; ".join(parts)
