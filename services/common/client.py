"""Calling other services: actions and registry queries over a Zenoh session."""

from __future__ import annotations

import contextlib
from typing import Any, Protocol, TypeVar

import zenoh
from pydantic import BaseModel

from schemas import keys
from schemas.catalog import ActionSpec, Result
from schemas.messages import ActionErrorCode, ActionReply, ActionRequest, LockstepNote, RegistryReply
from services.common.codec import DecodeError, decode, encode
from services.common.errors import ActionFailed, ActionUnavailable

R = TypeVar("R", bound=Result)


class Stepper(Protocol):
    """A node in lockstep: the step its requests belong to, and what their replies say was published."""

    lockstep: bool
    current_step_ns: int | None

    def published_counts(self) -> dict[str, int]:
        """What the node has sent and learned of, per key (a request carries it to the callee)."""
        ...

    def learn(self, counts: dict[str, int], *, absorb: bool = False) -> None:
        """Take the callee's published counts from a reply (``absorb``: and hand over what it sent until then)."""
        ...


class ServiceClient:
    """Requests actions and registries of the services of one robot."""

    def __init__(
        self,
        session: zenoh.Session,
        *,
        robot: str = keys.DEFAULT_ROBOT,
        caller: str = "client",
        stepper: Stepper | None = None,
        absorb: bool = False,
    ) -> None:
        """``stepper``: the calling node, whose requests then take part in lockstep (``Node.client``);
        ``absorb``: in lockstep, what the callee published before it replied is handed to the caller's
        callbacks as the reply arrives, as it would have been in a free-running run."""
        self.session, self.robot, self.caller = session, robot, caller
        self.stepper, self.absorb = stepper, absorb

    def _first_reply(self, selector: str, payload: bytes | None, timeout_s: float) -> tuple[bytes, bool]:
        stepper = self.stepper
        note = None
        if stepper is not None and stepper.lockstep and stepper.current_step_ns is not None:
            note = encode(LockstepNote(step_ns=stepper.current_step_ns, published=stepper.published_counts()))
        replies = self.session.get(
            selector,
            payload=payload,
            timeout=timeout_s,
            encoding=zenoh.Encoding.APPLICATION_JSON if payload else None,
            attachment=note,
        )
        for reply in replies:
            if reply.ok is not None:
                if stepper is not None and reply.ok.attachment is not None:
                    with contextlib.suppress(DecodeError):  # not a lockstep reply: nothing to learn
                        stepper.learn(decode(reply.ok.attachment.to_bytes(), LockstepNote).published,
                                      absorb=self.absorb)  # fmt: skip
                return reply.ok.payload.to_bytes(), True
            if reply.err is not None:
                return reply.err.payload.to_bytes(), False
        raise ActionUnavailable(f"no reply on {selector} within {timeout_s} s")

    def call(
        self, service: str, action: str, params: BaseModel | dict[str, Any] | None = None, *, timeout_s: float = 2.0
    ) -> ActionReply:
        """Run ``service``'s ``action``; the reply on success, ``ActionFailed`` or ``ActionUnavailable`` else."""
        values = params.model_dump(mode="json") if isinstance(params, BaseModel) else dict(params or {})
        request = ActionRequest(params=values, caller=self.caller)
        selector = keys.ACTION.key(robot=self.robot, service=service, name=action)
        raw, ok = self._first_reply(selector, encode(request), timeout_s)
        try:
            reply = decode(raw, ActionReply)
        except DecodeError as error:
            reply = ActionReply(
                service=service,
                action=action,
                ok=False,
                code=ActionErrorCode.FAILED.value,
                message=f"unreadable reply: {error}",
            )
        if not ok or not reply.ok:
            raise ActionFailed(reply)
        return reply

    def run(self, spec: ActionSpec, result: type[R], params: BaseModel | None = None, *, timeout_s: float = 2.0) -> R:
        """Run the catalog action ``spec``; its ``result`` model (the catalog's), read from the reply.
        ``ActionFailed`` carries one of ``spec.errors`` or a generic code."""
        if spec.result is not result:
            raise TypeError(f"{spec.service}/{spec.name} answers {spec.result.__name__}, not {result.__name__}")
        reply = self.call(spec.service, spec.name, params, timeout_s=timeout_s)
        return result.model_validate(reply.result)

    def registry(self, service: str, *, timeout_s: float = 2.0) -> RegistryReply:
        """The registry of ``service``; ``ActionUnavailable`` if it does not answer."""
        raw, _ok = self._first_reply(keys.REGISTRY.key(robot=self.robot, service=service), None, timeout_s)
        return decode(raw, RegistryReply)

    def alive(self, *, timeout_s: float = 1.0) -> set[str]:
        """Names of the services whose liveliness token is held now."""
        pattern = keys.ALIVE.pattern(robot=self.robot)
        names = set()
        for reply in self.session.liveliness().get(pattern, timeout=timeout_s):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr).split("/")[-2])
        return names
