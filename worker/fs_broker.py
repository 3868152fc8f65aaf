"""The embedded broker: kombu's ``filesystem`` transport with atomic message files.

kombu's filesystem channel creates a message file and then writes it; a consumer listing the folder
in between moves the empty file away, fails to decode it (``JSONDecodeError``) and the message is
gone (seen in the soak test: the worker process died and the job it held ran twice). Here a message
is written to a name no consumer matches and renamed into place, which is atomic on one filesystem.
"""

from __future__ import annotations

import os
import uuid
from time import monotonic

from kombu.exceptions import ChannelError
from kombu.transport import filesystem
from kombu.utils.encoding import str_to_bytes
from kombu.utils.json import dumps


class Channel(filesystem.Channel):
    def _put(self, queue, payload, **kwargs):  # type: ignore[override]  # filesystem.Channel's own signature
        """Put ``payload`` onto ``queue``: write ``<name>.part``, then rename it to ``<name>``."""
        name = f"{int(round(monotonic() * 1000))}_{uuid.uuid4()}.{queue}.msg"
        final = os.path.join(self.data_folder_out, name)
        partial = os.path.join(self.data_folder_out, f"part-{uuid.uuid4()}.part")
        try:
            with open(partial, "wb") as f:
                f.write(str_to_bytes(dumps(payload)))
            os.replace(partial, final)
        except OSError as exc:
            raise ChannelError(f"cannot add file {final!r} to the queue folder") from exc


class Transport(filesystem.Transport):
    Channel = Channel


#: what ``broker_transport`` names for the embedded broker
TRANSPORT = f"{__name__}:Transport"
