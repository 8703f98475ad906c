"""Across two hosts (README, docs/security.md "Two hosts over TLS"), on loopback: two `hil router`s linked over TLS,
the EMT and controller nodes on one, the TSA, FDNE and recorder on the other, every node a client of its own
router. The lockstep payloads are bit-identical to the one-router `hil run` of the same config; a router that does
not trust the other's certificate gets no link (real routers, real processes, real MCAP)."""
import datetime
import ipaddress
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from hil.runtime import bus as busmod
from tests.runtime.conftest import hil
from tests.test_hostile_messages import KUNDUR, PHYSICS, _physics

pytestmark = pytest.mark.integration


def make_certificates(d: Path, host: str = "localhost") -> dict[str, Path]:
    """A CA and a certificate it signs for `host` (and 127.0.0.1), as the docs' openssl recipe makes them."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    life = dict(not_valid_before=now - datetime.timedelta(minutes=5), not_valid_after=now + datetime.timedelta(days=1))

    def build(subject, issuer, pub, sign_key, ext):
        b = x509.CertificateBuilder().subject_name(subject).issuer_name(issuer).public_key(pub)
        b = b.serial_number(x509.random_serial_number()).not_valid_before(life["not_valid_before"])
        b = b.not_valid_after(life["not_valid_after"])
        for e, critical in ext:
            b = b.add_extension(e, critical=critical)
        return b.sign(sign_key, hashes.SHA256())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "hil test CA")])
    ca = build(ca_name, ca_name, ca_key.public_key(), ca_key, [(x509.BasicConstraints(ca=True, path_length=None), True)])
    key = ec.generate_private_key(ec.SECP256R1())
    cert = build(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)]), ca_name, key.public_key(), ca_key,
                 [(x509.SubjectAlternativeName([x509.DNSName(host), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                   False)])
    d.mkdir(parents=True, exist_ok=True)
    out = {"ca": d / "ca.pem", "cert": d / "cert.pem", "key": d / "key.pem"}
    out["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    out["cert"].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    out["key"].write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                             serialization.NoEncryption()))
    os.chmod(out["key"], 0o600)
    return out


def _router(*args):
    return subprocess.Popen([sys.executable, "-m", "hil", "router", *args], stderr=subprocess.PIPE, text=True)


def _sees(ep_a: str, ep_b: str, timeout_s: float = 10.0) -> bool:
    """Does a put through router A reach a subscriber on router B?"""
    def client(ep):
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([ep]))
        return zenoh.open(c)

    a, b = client(ep_a), client(ep_b)
    got = []
    b.declare_subscriber("probe/**", lambda s: got.append(1))
    t_end = time.monotonic() + timeout_s
    while not got and time.monotonic() < t_end:
        a.put("probe/x", b"x")
        time.sleep(0.2)
    a.close(), b.close()
    return bool(got)


def test_two_routers_over_tls_give_the_one_router_payloads(tmp_path, run_id):
    args = ("--config", KUNDUR, "--duration", "3", "--mode", "lockstep", "--run-id", run_id)
    one = tmp_path / "one.mcap"
    r = hil("run", KUNDUR, *args[2:], "--record", str(one), timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]

    certs = make_certificates(tmp_path / "tls")
    pa, pt, pb, pc = (busmod.free_tcp_port() for _ in range(4))
    ep_a, ep_b, ep_c = f"tcp/127.0.0.1:{pa}", f"tcp/127.0.0.1:{pb}", f"tcp/127.0.0.1:{pc}"
    routers = [_router("--listen", ep_a, "--listen", f"tls/localhost:{pt}", "--tls-ca", str(certs["ca"]),
                       "--tls-cert", str(certs["cert"]), "--tls-key", str(certs["key"])),
               _router("--listen", ep_b, "--connect", f"tls/localhost:{pt}", "--tls-ca", str(certs["ca"]))]
    procs = {}
    two = tmp_path / "two.mcap"
    try:
        assert busmod.wait_listening(ep_a) and busmod.wait_listening(ep_b)
        assert _sees(ep_a, ep_b)                                 # the TLS link carries the run
        other = make_certificates(tmp_path / "other")           # a CA that did not sign A's certificate
        routers.append(_router("--listen", ep_c, "--connect", f"tls/localhost:{pt}", "--tls-ca", str(other["ca"])))
        assert busmod.wait_listening(ep_c)
        assert not _sees(ep_a, ep_c, timeout_s=3.0)             # ...and only with a certificate it trusts
        host = {"recorder": ep_b, "tsa": ep_b, "fdne": ep_b, "controller": ep_a, "emt": ep_a}
        for name, ep in host.items():   # recorder first; the clock last (it waits for the others anyway)
            env = dict(os.environ, HIL_ZENOH_CONNECT=ep)
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", "hil", "node", name, *args, "--record", str(two), "--set", 'bus.mode="client"',
                 "--set", "run.sched_fifo=false"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                text=True)
        errs = {}
        for name, p in procs.items():
            errs[name] = p.communicate(timeout=400)[1]
            assert p.returncode == 0, (name, errs[name][-2000:])
    finally:
        for p in [*procs.values(), *routers]:
            if p.poll() is None:
                p.kill()
                p.communicate()
    a, b = _physics(one), _physics(two)
    for topic in PHYSICS:
        assert len(a[topic]) > 100, topic
        assert a[topic] == b[topic], f"{topic}: two routers changed the payloads"
