"""``gcs serve`` binds to loopback by default; beyond it, it needs TLS and a credential, or an
explicit --accept-exposure-risk. TLS is served for real by uvicorn on 127.0.0.1 (a self-signed
certificate made with openssl); binding beyond loopback is only ever refused here, never done."""

from __future__ import annotations

import shutil
import ssl
import subprocess

import httpx
import pytest
from click.testing import CliRunner
from service_helpers import AUTH, TOKEN

from gcs.api.server import ServiceProcess
from gcs.cli import main
from gcs.cli.serve_cmd import exposure_refusal
from gcs.settings import Settings, is_loopback


@pytest.mark.parametrize(("host", "loopback"), [
    ("127.0.0.1", True), ("127.0.0.2", True), ("localhost", True), ("::1", True), ("[::1]", True),
    ("0.0.0.0", False), ("::", False), ("192.168.1.10", False), ("gcs.example.org", False),
])
def test_what_counts_as_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback
    # reads need a credential by default exactly when the service is reachable from elsewhere
    assert Settings(host=host).reads_need_credential is (not loopback)


def test_beyond_loopback_needs_tls_and_a_credential() -> None:
    assert exposure_refusal("127.0.0.1", tls=False, credentials=False) is None
    assert exposure_refusal("0.0.0.0", tls=True, credentials=True) is None
    both = exposure_refusal("0.0.0.0", tls=False, credentials=False)
    assert both is not None and "TLS (--ssl-certfile and --ssl-keyfile)" in both and "a credential" in both
    only_tls = exposure_refusal("10.0.0.5", tls=False, credentials=True)
    assert only_tls is not None and "TLS" in only_tls and "credential" not in only_tls
    only_cred = exposure_refusal("10.0.0.5", tls=True, credentials=False)
    assert only_cred is not None and "a credential" in only_cred and "TLS" not in only_cred


def _serve(tmp_path, *args: str, env: dict[str, str] | None = None):
    return CliRunner().invoke(main, ["serve", "--db", f"sqlite:///{tmp_path / 'gcs.db'}", "--port", "0", *args],
                              env={"GCS_API_TOKEN": "", **(env or {})})


def test_gcs_serve_refuses_to_bind_beyond_loopback_without_tls_or_a_credential(tmp_path) -> None:
    result = _serve(tmp_path, "--host", "0.0.0.0")
    assert result.exit_code == 1, result.output
    assert "binding 0.0.0.0 exposes the service beyond this machine" in result.output
    assert "TLS (--ssl-certfile and --ssl-keyfile)" in result.output and "--accept-exposure-risk" in result.output
    with_token = _serve(tmp_path, "--host", "0.0.0.0", env={"GCS_API_TOKEN": TOKEN})
    assert with_token.exit_code == 1 and "a credential" not in with_token.output and "TLS" in with_token.output


@pytest.fixture(scope="module")
def certificate(tmp_path_factory) -> tuple[str, str]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: no self-signed certificate to serve TLS with")
    folder = tmp_path_factory.mktemp("tls")
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj",
                    "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True, timeout=60)
    return str(cert), str(key)


def test_bad_tls_files_are_named_before_anything_is_bound(tmp_path, certificate) -> None:
    cert, key = certificate
    half = _serve(tmp_path, "--ssl-certfile", cert)
    assert half.exit_code == 2 and "--ssl-certfile and --ssl-keyfile go together" in half.output
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("-----BEGIN CERTIFICATE-----\nnot a certificate\n-----END CERTIFICATE-----\n")
    bad = _serve(tmp_path, "--ssl-certfile", str(garbage), "--ssl-keyfile", key)
    assert bad.exit_code == 2 and f"cannot use {garbage} with {key} for TLS" in bad.output
    swapped = _serve(tmp_path, "--ssl-certfile", key, "--ssl-keyfile", cert)
    assert swapped.exit_code == 2 and "for TLS" in swapped.output


def test_the_service_serves_https_with_the_given_certificate(tmp_path, certificate) -> None:
    cert, key = certificate
    with ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                        log_path=tmp_path / "serve.log", plan_executor="thread",
                        serve_args=("--ssl-certfile", cert, "--ssl-keyfile", key)) as svc:
        assert svc.url.startswith("https://127.0.0.1:")
        trusted = ssl.create_default_context(cafile=cert)
        health = httpx.get(f"{svc.url}/api/v1/health", verify=trusted, headers=AUTH, timeout=30)
        assert health.status_code == 200, health.text
        with pytest.raises(httpx.ConnectError):  # an unknown certificate is refused by a verifying client
            httpx.get(f"{svc.url}/api/v1/health", timeout=30)
        plain = svc.url.replace("https://", "http://")
        with pytest.raises(httpx.HTTPError):  # and plain HTTP gets no API
            httpx.get(f"{plain}/api/v1/health", timeout=30).raise_for_status()
