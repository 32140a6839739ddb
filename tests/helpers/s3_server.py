"""An S3-compatible HTTP server for tests and benchmarks: moto's standalone server in a subprocess
on a free local port (a real server, spoken to by a real boto3 client over HTTP)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

ENV = {"AWS_ACCESS_KEY_ID": "vln3d-test", "AWS_SECRET_ACCESS_KEY": "vln3d-test-secret",
       "AWS_DEFAULT_REGION": "us-east-1"}


def available() -> str:
    """"" when boto3 and moto's server can be imported, else why not."""
    for mod in ("boto3", "moto.server", "flask"):
        try:
            __import__(mod)
        except ImportError:
            return f"{mod} is not installed (pip install 'vln3d[remote]' 'moto[server]')"
    return ""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def s3_server(bucket: str = "vln3d-cache") -> Iterator[str]:
    """Start the server, create ``bucket``; yields the endpoint URL (credentials: :data:`ENV`)."""
    import boto3

    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **ENV})
    endpoint = f"http://127.0.0.1:{port}"
    try:
        client = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1",
                              aws_access_key_id=ENV["AWS_ACCESS_KEY_ID"],
                              aws_secret_access_key=ENV["AWS_SECRET_ACCESS_KEY"])
        for _ in range(300):
            try:
                client.create_bucket(Bucket=bucket)
                break
            except Exception:
                if proc.poll() is not None:
                    raise RuntimeError("moto's S3 server did not start") from None
                time.sleep(0.05)
        else:
            raise RuntimeError(f"moto's S3 server did not answer on {endpoint}")
        yield endpoint
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)
