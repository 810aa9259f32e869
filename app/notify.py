"""A failed action shown to the user: one line in a red notification; the server keeps running."""

from __future__ import annotations

import viser


def notify_error(client: viser.ClientHandle, title: str, exc: BaseException) -> None:
    """The first line of the error (its type where it has no message), closed after 8 s."""
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    client.add_notification(title, msg, color="red", auto_close_seconds=8.0)
