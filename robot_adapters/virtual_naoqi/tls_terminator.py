"""A TLS terminator on loopback: `tcps://` clients in front, a plain libqi endpoint behind.

libqi cannot serve TLS from Python, while NAOqi 2.9 speaks only `tcps://`; this
accepts TLS with a self-signed certificate made on the spot (libqi clients do
not verify it, like against a real robot) and relays bytes both ways.
"""

from __future__ import annotations

import datetime
import socket
import ssl
import tempfile
import threading
from pathlib import Path

CHUNK_BYTES = 65536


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
    def __init__(self, listen_host: str, listen_port: int, backend_host: str, backend_port: int) -> None:
        self._backend = (backend_host, backend_port)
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
        try:
            secure = self._context.wrap_socket(client, server_side=True)
        except (ssl.SSLError, OSError):  # e.g. a plain client on the TLS port: it just gets disconnected
            client.close()
            return
        try:
            backend = socket.create_connection(self._backend)
        except OSError:
            secure.close()
            return
        threading.Thread(target=self._pump, args=(backend, secure), daemon=True).start()
        self._pump(secure, backend)

    @staticmethod
    def _pump(source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(CHUNK_BYTES):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for s in (source, sink):
                try:
                    s.close()
                except OSError:
                    pass

    def close(self) -> None:
        self._closed.set()
        self._server.close()
        self._tmp.cleanup()
