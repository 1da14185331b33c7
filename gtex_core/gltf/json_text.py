"""glTF JSON read and written so that every document that parses is written back as valid JSON, the same values.

Python's ``json`` reads a number beyond a double's range (``1e400``, valid JSON) as infinity and writes it back as
``Infinity``, which is not JSON (the validator and browsers refuse the file); it writes a lone surrogate in a name
(``"\\ud800"``, valid JSON) raw, which UTF-8 cannot encode. :func:`loads` keeps such a number as written
(:class:`RawNumber`), reads the non-JSON literals ``NaN``/``Infinity`` (trimesh writes them in accessor bounds) only
where asked to and refuses a document nested past what the reader follows; :func:`dumps` writes the kept tokens
back as they were and escapes lone surrogates.
"""

from __future__ import annotations

import json
import math
import re
import secrets

from ..errors import GTexError

#: Lone UTF-16 surrogates: valid in JSON as escapes, not encodable as UTF-8.
_SURROGATE = re.compile("[\ud800-\udfff]")


class JsonTextError(GTexError, ValueError):
    """Text that is not a JSON document the glTF reader can keep."""


class RawNumber:
    """A JSON number beyond a double's range, kept as its token so that it is written back unchanged.

    Attributes:
        token: the number as the file wrote it (e.g. ``"1e400"``).
    """

    __slots__ = ("token",)

    def __init__(self, token: str):
        self.token = token

    def __repr__(self) -> str:
        return f"RawNumber({self.token!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, RawNumber) and other.token == self.token

    def __hash__(self) -> int:
        return hash(self.token)

    def __deepcopy__(self, memo) -> RawNumber:
        return self


def _number(token: str):
    value = float(token)
    return value if math.isfinite(value) else RawNumber(token)


def _not_json(token: str):
    raise JsonTextError(f"'{token}' is not a JSON number")


def loads(data: bytes | str, name: str, literals: bool = False) -> dict:
    """The JSON object in ``data``; numbers beyond a double's range are :class:`RawNumber`, and so are the
    literals ``NaN``/``Infinity`` when ``literals`` (text that is read, never written back).

    Raises:
        JsonTextError: not JSON (``NaN``/``Infinity`` unless ``literals``), not an object, or nested too deep.
    """
    try:
        doc = json.loads(data, parse_float=_number, parse_constant=RawNumber if literals else _not_json)
    except JsonTextError as exc:
        raise JsonTextError(f"{name}: the glTF JSON is not valid JSON ({exc})") from None
    except RecursionError:
        raise JsonTextError(f"{name}: the glTF JSON is nested too deeply to read (an extras or extension value "
                            "thousands of levels deep); flatten it and export again") from None
    except ValueError as exc:  # JSONDecodeError, and bytes that are not UTF-8
        raise JsonTextError(f"{name}: the glTF JSON does not parse ({exc})") from None
    if not isinstance(doc, dict):
        raise JsonTextError(f"{name}: the glTF JSON is not an object")
    return doc


def dumps(doc: dict) -> str:
    """Compact JSON text of ``doc``: kept :class:`RawNumber` tokens as they were, lone surrogates escaped.

    Raises:
        ValueError: a float NaN or infinity in ``doc`` (a value the code computed, not one it read).
    """
    raws: dict[str, str] = {}
    nonce = secrets.token_hex(8)

    def encode(value):
        if isinstance(value, RawNumber):
            key = f"\x01gtex-raw-{nonce}-{len(raws)}"
            raws[key] = value.token
            return key
        raise TypeError(f"{type(value).__name__} is not JSON")

    text = json.dumps(doc, separators=(",", ":"), ensure_ascii=False, allow_nan=False, default=encode)
    text = _SURROGATE.sub(lambda m: f"\\u{ord(m.group()):04x}", text)
    for key, token in raws.items():
        text = text.replace(json.dumps(key, ensure_ascii=False), token, 1)
    return text
