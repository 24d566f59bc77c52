"""A TLS terminator on loopback: `tcps://` clients in front, a plain libqi endpoint behind.

libqi cannot serve TLS from Python, while NAOqi 2.9 speaks only `tcps://`; this
accepts TLS with a self-signed certificate made on the spot (libqi clients do
not verify it, like against a real robot) and relays bytes both ways.

A NAOqi 2.9 robot also refuses a wrong user or password, and Python's qi cannot
check credentials on the server side, so the terminator reads the client's first
libqi messages itself. A libqi message is a 28-byte header (the magic 42 de ad 42,
then little-endian id u32, payload size u32, version u16, type u8, flags u8,
service u32, object u32, action u32) and its payload. A client opens with a call
to service 0, object 0, action 8 ("authenticate") whose payload is a
map<string, dynamic>: its socket capabilities (bools) plus the authenticator's
data under "auth_"-prefixed keys ("auth_user", "auth_token"). Only a call with
the right user and token is passed on, with everything after it, unchanged.
A refused call gets what libqi's own server sends: an error reply to the call,
then the connection closes. qi 3.1.5's client drops that reply unread (libqi 4.0.3
reads an error answer to its authenticate call as a broken link): it reports only
"disconnected", as it would against libqi's own server.
"""

from __future__ import annotations

import datetime
import hmac
import logging
import socket
import ssl
import struct
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

log = logging.getLogger(__name__)

CHUNK_BYTES = 65536
MAGIC = b"\x42\xde\xad\x42"  # in this byte order on the wire; the other header fields are little-endian
HEADER_AFTER_MAGIC = struct.Struct("<IIHBBIII")
HEADER_BYTES = len(MAGIC) + HEADER_AFTER_MAGIC.size
TYPE_CALL, TYPE_ERROR, TYPE_CAPABILITY = 1, 3, 6
FLAG_DYNAMIC_PAYLOAD = 1  # the payload is a dynamic value (signature first) instead of the call's own type
SERVICE_SERVER, OBJECT_NONE, ACTION_AUTHENTICATE = 0, 0, 8
AUTHENTICATE_ADDRESS = (SERVICE_SERVER, OBJECT_NONE, ACTION_AUTHENTICATE)
CAPABILITY_MAP_SIGNATURE = "{sm}"
# A real authenticate call is about 250 bytes: anything far bigger is refused before it is read.
MAX_AUTH_MESSAGE_BYTES = 64 * 1024
MAX_MESSAGES_BEFORE_AUTH = 8  # capability messages a client may send before it authenticates
MAX_DYNAMIC_DEPTH = 4  # the authenticator's values arrive wrapped twice ("m" holding "m" holding "s")
HANDSHAKE_TIMEOUT_S = 10.0  # TLS handshake and authentication together: a silent client is dropped
SCALAR_BYTES = {"v": 0, "b": 1, "c": 1, "C": 1, "w": 2, "W": 2, "i": 4, "I": 4, "l": 8, "L": 8, "f": 4, "d": 8}
WRONG_CREDENTIALS = "Authentication failed: wrong user or password"
MALFORMED_AUTH = "Authentication failed: malformed authentication data"


class ProtocolError(ValueError):
    """Bytes that are not the libqi messages a connecting client sends."""


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        if not self.user or not self.password:
            raise ValueError("the virtual Pepper's credentials need a user and a password")


class Header(NamedTuple):
    id: int
    size: int
    version: int
    type: int
    flags: int
    service: int
    object: int
    action: int

    @property
    def is_authenticate(self) -> bool:
        return self.type == TYPE_CALL and (self.service, self.object, self.action) == AUTHENTICATE_ADDRESS


def parse_header(raw: bytes) -> Header:
    if len(raw) != HEADER_BYTES or raw[: len(MAGIC)] != MAGIC:
        raise ProtocolError("not a libqi message header")
    return Header(*HEADER_AFTER_MAGIC.unpack(raw[len(MAGIC) :]))


def encode_message(header: Header, payload: bytes) -> bytes:
    fields = header._replace(size=len(payload))
    return MAGIC + HEADER_AFTER_MAGIC.pack(*fields) + payload


def encode_string(text: str) -> bytes:
    data = text.encode("utf-8")
    return struct.pack("<I", len(data)) + data


def error_reply(call: Header, text: str) -> bytes:
    """libqi's error reply to a call: same id and address, type Error, the text as a dynamic string."""
    reply = call._replace(type=TYPE_ERROR, flags=0)
    return encode_message(reply, encode_string("s") + encode_string(text))


class _Cursor:
    """Reads libqi's binary encoding from a payload, refusing any length that runs past its end."""

    def __init__(self, data: bytes) -> None:
        self._data = data
        self._at = 0

    @property
    def at_end(self) -> bool:
        return self._at == len(self._data)

    def take(self, count: int) -> bytes:
        if count > len(self._data) - self._at:
            raise ProtocolError("a length runs past the end of the message")
        chunk = self._data[self._at : self._at + count]
        self._at += count
        return chunk

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as error:
            raise ProtocolError("a string is not UTF-8") from error

    def dynamic(self, depth: int = 0) -> object:
        """A dynamic value: its signature, then the value. Only strings matter here; other scalars are skipped."""
        if depth >= MAX_DYNAMIC_DEPTH:
            raise ProtocolError("dynamic values nested too deep")
        signature = self.string()
        if signature == "m":
            return self.dynamic(depth + 1)
        if signature == "s":
            return self.string()
        if signature == "r":
            return self.take(self.u32())
        if signature in SCALAR_BYTES:
            self.take(SCALAR_BYTES[signature])
            return None
        raise ProtocolError(f"unsupported value type {signature[:16]!r}")


def parse_capability_map(payload: bytes, dynamic_payload: bool = False) -> dict[str, object]:
    """The authenticate call's map<string, dynamic> (keys to strings; other values to None)."""
    cursor = _Cursor(payload)
    if dynamic_payload and cursor.string() != CAPABILITY_MAP_SIGNATURE:
        raise ProtocolError("the authentication data is not a capability map")
    entries = {}
    for _ in range(cursor.u32()):  # each entry takes at least 8 bytes, so a huge count fails on its own
        key = cursor.string()
        entries[key] = cursor.dynamic()
    if not cursor.at_end:
        raise ProtocolError("bytes left after the authentication data")
    return entries


def _utf8(value: object) -> bytes:
    return value.encode("utf-8") if isinstance(value, str) else b""


def credentials_match(auth_data: Mapping[str, object], expected: Credentials) -> bool:
    """Both compared in constant time, and both always compared, so timing tells nothing of either."""
    user_ok = hmac.compare_digest(_utf8(auth_data.get("auth_user")), expected.user.encode("utf-8"))
    token_ok = hmac.compare_digest(_utf8(auth_data.get("auth_token")), expected.password.encode("utf-8"))
    return user_ok & token_ok


def refusal(header: Header, payload: bytes, expected: Credentials) -> str | None:
    """Why this first non-capability message must be refused, or None when it authenticates the client."""
    if not header.is_authenticate:
        return (
            f"Expected authentication (service #{SERVICE_SERVER}, type #{TYPE_CALL}, action #{ACTION_AUTHENTICATE}), "
            f"received service #{header.service}, type #{header.type}, action #{header.action}"
        )
    try:
        auth_data = parse_capability_map(payload, bool(header.flags & FLAG_DYNAMIC_PAYLOAD))
    except ProtocolError:
        return MALFORMED_AUTH
    return None if credentials_match(auth_data, expected) else WRONG_CREDENTIALS


def _read_exactly(sock: socket.socket, count: int, seen: bytearray, deadline: float) -> bytes:
    """`count` bytes, also kept in `seen`; a client that trickles them in is cut off at the deadline."""
    chunk = bytearray()
    while len(chunk) < count:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("no authentication in time")
        sock.settimeout(remaining)
        data = sock.recv(count - len(chunk))
        if not data:
            raise ConnectionError("the client closed the connection")
        chunk += data
    seen += chunk
    return bytes(chunk)


def _read_header(sock: socket.socket, seen: bytearray, deadline: float) -> Header:
    magic = _read_exactly(sock, len(MAGIC), seen, deadline)  # checked first: garbage is dropped at once
    if magic != MAGIC:
        raise ProtocolError("not a libqi message")
    return parse_header(magic + _read_exactly(sock, HEADER_AFTER_MAGIC.size, seen, deadline))


def admit(sock: socket.socket, expected: Credentials, deadline: float) -> bytes | None:
    """The bytes the client sent up to and including its authenticate call when that call carries the right
    credentials; None when the client is refused (it got an error reply if it made a call)."""
    seen = bytearray()
    try:
        for _ in range(MAX_MESSAGES_BEFORE_AUTH):
            header = _read_header(sock, seen, deadline)
            if header.size > MAX_AUTH_MESSAGE_BYTES:
                raise ProtocolError(f"a {header.size}-byte message before authentication")
            payload = _read_exactly(sock, header.size, seen, deadline)
            if header.type == TYPE_CAPABILITY:
                continue
            reason = refusal(header, payload, expected)
            if reason is None:
                return bytes(seen)
            log.info("refused a client: %s", reason)
            if header.type == TYPE_CALL:
                sock.sendall(error_reply(header, reason))
            return None
        log.info("refused a client: no authentication within %d messages", MAX_MESSAGES_BEFORE_AUTH)
    except ProtocolError as error:
        log.info("refused a client: %s", error)
    except OSError:  # closed, reset or silent past the timeout
        pass
    return None


def _close(*sockets: socket.socket) -> None:
    for s in sockets:
        try:
            s.close()
        except OSError:
            pass


def self_signed_certificate(
    directory: Path, common_name: str = "virtual-pepper", hosts: tuple[str, ...] = (), days: int = 30
) -> tuple[Path, Path]:
    """(certificate, private key) PEM files, the key 0600. `hosts` (names or IP addresses) go in the subject
    alternative names, which clients that verify the certificate (zenoh's TLS) check."""
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
    )
    if hosts:

        def alternative(host: str) -> x509.GeneralName:
            try:
                return x509.IPAddress(ipaddress.ip_address(host))
            except ValueError:
                return x509.DNSName(host)

        builder = builder.add_extension(x509.SubjectAlternativeName([alternative(h) for h in hosts]), critical=False)
    certificate = builder.sign(key, hashes.SHA256())
    cert_path, key_path = directory / "cert.pem", directory / "key.pem"
    cert_path.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    key_path.chmod(0o600)
    return cert_path, key_path


class TlsTerminator:
    def __init__(
        self,
        listen_host: str,
        listen_port: int,
        backend_host: str,
        backend_port: int,
        credentials: Credentials,
        handshake_timeout_s: float = HANDSHAKE_TIMEOUT_S,
    ) -> None:
        self._backend = (backend_host, backend_port)
        self._credentials = credentials
        self._handshake_timeout_s = handshake_timeout_s
        self._tmp = tempfile.TemporaryDirectory(prefix="virtual-pepper-tls-")
        cert, key = self_signed_certificate(Path(self._tmp.name))
        self._context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        self._context.load_cert_chain(cert, key)
        self._server = socket.create_server((listen_host, listen_port))
        self.port = self._server.getsockname()[1]
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="tls-terminator", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._server.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(client,), daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        deadline = time.monotonic() + self._handshake_timeout_s
        client.settimeout(self._handshake_timeout_s)
        try:
            secure = self._context.wrap_socket(client, server_side=True)
        except (ssl.SSLError, OSError):  # e.g. a plain client on the TLS port: it just gets disconnected
            _close(client)
            return
        admitted = admit(secure, self._credentials, deadline)
        if admitted is None:
            _close(secure)
            return
        try:
            backend = socket.create_connection(self._backend)
        except OSError:
            _close(secure)
            return
        secure.settimeout(None)
        threading.Thread(target=self._pump, args=(backend, secure), daemon=True).start()
        self._pump(secure, backend, first=admitted)

    @staticmethod
    def _pump(source: socket.socket, sink: socket.socket, first: bytes = b"") -> None:
        try:
            if first:
                sink.sendall(first)
            while data := source.recv(CHUNK_BYTES):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            _close(source, sink)

    def close(self) -> None:
        self._closed.set()
        self._server.close()
        self._tmp.cleanup()
