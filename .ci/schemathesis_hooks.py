"""Schemathesis hooks for .ci/schemathesis (loaded through SCHEMATHESIS_HOOKS)."""

import json

import schemathesis


@schemathesis.serializer("application/x-bincode")
def bincode_as_hostile_bytes(ctx, value):
    """Schemathesis cannot lay out bincode (fields go in the Rust struct's order, unnamed), so
    the JSON text of the generated value goes to the bincode decoder as arbitrary bytes: it must
    answer a documented 4xx (`400 malformed_bincode`), never a 5xx. Well-formed bincode is
    covered by the tests and the `bincode_batch` / `relocalize_body` fuzz targets."""
    return json.dumps(value, default=str).encode()
