"""Where a remote cache's bytes live: a directory, S3 (or any S3-compatible service), or an fsspec URL.

A backend knows only relative paths (``objects/ab/<hex>.npy``, ``runs/ab/<hex>.json``) and five
operations: list a prefix, read, download, upload, exists. An upload is atomic — a reader sees
the whole file or nothing (a directory writes a temporary name and renames it; an S3 PUT is
atomic) — so an interrupted push leaves nothing that looks complete. Bytes are hashed as they
pass (one read of each file): a download returns the sha256 of what it wrote, and an upload
given ``expect`` sends nothing whose bytes do not hash to it (a damaged local copy). A folder
remote does not fsync what it writes: every copy is hashed when it is read back, so a file a
power cut damaged is refused then, and sent again by the next push (its size differs).

Credentials never travel in a URL: one with a user, a password or a secret-looking query is
refused, and every message names the remote by :func:`redact`. S3 credentials come from the
environment (``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY``, ``AWS_PROFILE``) or the SDK's
usual files (``~/.aws/credentials``); the endpoint of an S3-compatible service from
``remote.endpoint_url`` or ``$AWS_ENDPOINT_URL``.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import importlib.util
import os
import re
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import parse_qsl, urlsplit, urlunsplit

from vln3d import digests
from vln3d.errors import ConfigError, CorruptObjectError, Vln3dError
from vln3d.store.objects import digest_file

_SECRET_QUERY = re.compile(r"key|secret|token|signature|password|credential|sig$", re.IGNORECASE)
_PART = 1 << 20


class RemoteError(Vln3dError):
    """A remote cannot be reached, refuses a request, or holds something unreadable; names it."""


def redact(url: str) -> str:
    """``url`` with any user, password and secret-looking query value written ``***``."""
    parts = urlsplit(url)
    netloc = parts.netloc
    if "@" in netloc:
        netloc = "***@" + netloc.rsplit("@", 1)[1]
    query = "&".join(f"{k}={'***' if _SECRET_QUERY.search(k) else v}" for k, v in parse_qsl(parts.query))
    return urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def check_url(url: str, where: str = "remote.url") -> None:
    """Refuse a URL that carries credentials (the message shows it redacted)."""
    parts = urlsplit(url)
    secret_query = any(_SECRET_QUERY.search(k) for k, _ in parse_qsl(parts.query))
    if parts.username or parts.password or "@" in parts.netloc or secret_query:
        raise ConfigError(f"{where} {redact(url)}: credentials in a URL are refused (they would end up in "
                          "configs, logs and shell history); give them in the environment (AWS_ACCESS_KEY_ID, "
                          "AWS_SECRET_ACCESS_KEY, AWS_PROFILE) or the SDK's files (~/.aws/credentials)")


class Backend(Protocol):
    """A remote's bytes by relative path."""

    where: str  # the remote, redacted, for messages

    def list(self, prefix: str) -> dict[str, int]: ...  # relative path -> size, of every file under prefix

    def read(self, rel: str) -> bytes | None: ...  # None when absent

    def download(self, rel: str, dest: Path) -> str | None: ...  # the sha256 of what it wrote; None when absent

    def upload(self, src: Path, rel: str, expect: str = "") -> None: ...  # atomic; ``expect``: the bytes' sha256

    def size(self, rel: str) -> int | None: ...  # None when absent (one request: HEAD, stat)

    def exists(self, rel: str) -> bool: ...

    def checksum(self, rel: str) -> str | None: ...  # "sha256:<hex>" of its bytes where cheap, else None

    def delete(self, rel: str) -> None: ...

    def ages(self, prefix: str) -> dict[str, float]: ...  # relative path -> seconds since written, partial uploads too


class DirectoryBackend:
    """A local or mounted folder (NFS, a USB disk): the store's own layout under it."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.where = str(self.root)

    def list(self, prefix: str) -> dict[str, int]:
        base = self.root / prefix
        out: dict[str, int] = {}
        for folder, _, files in os.walk(base):
            for name in files:
                if name.startswith("."):
                    continue  # an upload in progress
                p = Path(folder) / name
                with contextlib.suppress(FileNotFoundError):
                    out[p.relative_to(self.root).as_posix()] = p.stat().st_size
        return out

    def read(self, rel: str) -> bytes | None:
        try:
            return (self.root / rel).read_bytes()
        except FileNotFoundError:
            return None

    def download(self, rel: str, dest: Path) -> str | None:
        try:
            with open(self.root / rel, "rb") as src:
                return _copy_hashing(src, dest)
        except FileNotFoundError:
            return None

    def upload(self, src: Path, rel: str, expect: str = "") -> None:
        final = self.root / rel
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.parent / f".{final.name}.{uuid.uuid4().hex}.part"
        try:
            with open(src, "rb") as f:
                got = _copy_hashing(f, tmp, durable=False)  # checked when read back (see the module docstring)
            if expect and got != expect:
                raise CorruptObjectError(f"{src} is damaged (its bytes hash to {got}, not {expect}): not sent; "
                                         "run `pipeline verify`")
            os.chmod(tmp, 0o444)
            os.replace(tmp, final)
        finally:
            tmp.unlink(missing_ok=True)

    def size(self, rel: str) -> int | None:
        try:
            return (self.root / rel).stat().st_size
        except FileNotFoundError:
            return None

    def exists(self, rel: str) -> bool:
        return (self.root / rel).exists()

    def checksum(self, rel: str) -> str | None:
        try:
            return digest_file(self.root / rel)  # a local or mounted disk: hashing is the cheap way
        except FileNotFoundError:
            return None

    def delete(self, rel: str) -> None:
        (self.root / rel).unlink(missing_ok=True)

    def ages(self, prefix: str) -> dict[str, float]:
        now, out = time.time(), {}
        for folder, _, files in os.walk(self.root / prefix):
            for name in files:
                p = Path(folder) / name
                with contextlib.suppress(FileNotFoundError):
                    out[p.relative_to(self.root).as_posix()] = now - p.stat().st_mtime
        return out


class S3Backend:
    """``s3://bucket/prefix`` through boto3 (the ``remote`` extra)."""

    def __init__(self, url: str, endpoint_url: str = "", region: str = "", jobs: int = 8) -> None:
        if importlib.util.find_spec("boto3") is None:
            raise ConfigError(f"remote {redact(url)}: S3 needs boto3: pip install 'vln3d[remote]'")
        parts = urlsplit(url)
        self.bucket, self.prefix = parts.netloc, parts.path.strip("/")
        if not self.bucket:
            raise ConfigError(f"remote.url {redact(url)!r}: write s3://BUCKET/PREFIX")
        self.where = redact(url)
        env = os.environ
        self.endpoint = endpoint_url or env.get("AWS_ENDPOINT_URL_S3") or env.get("AWS_ENDPOINT_URL") or ""
        if self.endpoint:
            check_url(self.endpoint, "remote.endpoint_url")
        self.region = region or os.environ.get("AWS_DEFAULT_REGION") or os.environ.get("AWS_REGION") or "us-east-1"
        self.jobs = jobs
        self._lock = threading.Lock()
        self._client: Any = None

    @property
    def client(self) -> Any:
        """The boto3 client, made on first use (a command that never talks to S3 never imports boto3)."""
        with self._lock:
            if self._client is None:
                import boto3
                import botocore.config

                cfg = botocore.config.Config(max_pool_connections=max(10, 2 * self.jobs),
                                             retries={"max_attempts": 5, "mode": "standard"})
                self._client = boto3.session.Session().client("s3", endpoint_url=self.endpoint or None,
                                                              region_name=self.region, config=cfg)
            return self._client

    @property
    def _errors(self) -> tuple[type[Exception], ...]:
        return (self.client.exceptions.ClientError, *_botocore_errors())

    def _key(self, rel: str) -> str:
        return f"{self.prefix}/{rel}" if self.prefix else rel

    def _fail(self, op: str, rel: str, e: Exception) -> RemoteError:
        return RemoteError(f"remote {self.where}: {op} {rel}: {_describe(e)}")

    def list(self, prefix: str) -> dict[str, int]:
        out: dict[str, int] = {}
        strip = len(self._key(""))
        try:
            for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket,
                                                                               Prefix=self._key(prefix)):
                for obj in page.get("Contents", ()):
                    out[obj["Key"][strip:]] = int(obj["Size"])
        except self._errors as e:
            raise self._fail("list", prefix, e) from None
        return out

    def read(self, rel: str) -> bytes | None:
        try:
            return self.client.get_object(Bucket=self.bucket, Key=self._key(rel))["Body"].read()
        except self._errors as e:
            if _absent(e):
                return None
            raise self._fail("read", rel, e) from None

    def download(self, rel: str, dest: Path) -> str | None:
        try:
            return _copy_hashing(self.client.get_object(Bucket=self.bucket, Key=self._key(rel))["Body"], dest)
        except self._errors as e:
            if _absent(e):
                return None
            raise self._fail("download", rel, e) from None

    def upload(self, src: Path, rel: str, expect: str = "") -> None:
        _check(src, expect)
        try:
            if src.stat().st_size < 64 * _PART:  # with its SHA-256, which S3 checks and keeps (checksum())
                with open(src, "rb") as f:
                    self.client.put_object(Bucket=self.bucket, Key=self._key(rel), Body=f, ChecksumAlgorithm="SHA256")
            else:  # multipart: the object appears when the last part is committed
                self.client.upload_file(str(src), self.bucket, self._key(rel))
        except self._errors as e:
            raise self._fail("upload", rel, e) from None

    def size(self, rel: str) -> int | None:
        try:
            return int(self.client.head_object(Bucket=self.bucket, Key=self._key(rel))["ContentLength"])
        except self._errors as e:
            if _absent(e):
                return None
            raise self._fail("look up", rel, e) from None

    def exists(self, rel: str) -> bool:
        return self.size(rel) is not None

    def checksum(self, rel: str) -> str | None:
        """The SHA-256 S3 keeps of a single-part upload (one HEAD); None for a multipart one."""
        try:
            head = self.client.head_object(Bucket=self.bucket, Key=self._key(rel), ChecksumMode="ENABLED")
        except self._errors as e:
            if _absent(e):
                return None
            raise self._fail("look up", rel, e) from None
        value = head.get("ChecksumSHA256") or ""
        if not value or "-" in value:  # absent, or a checksum of parts
            return None
        return digests.name(base64.b64decode(value).hex())

    def delete(self, rel: str) -> None:
        try:
            self.client.delete_object(Bucket=self.bucket, Key=self._key(rel))
        except self._errors as e:
            raise self._fail("delete", rel, e) from None

    def ages(self, prefix: str) -> dict[str, float]:
        out: dict[str, float] = {}
        strip, now = len(self._key("")), time.time()
        try:
            for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket,
                                                                               Prefix=self._key(prefix)):
                for obj in page.get("Contents", ()):
                    out[obj["Key"][strip:]] = now - obj["LastModified"].timestamp()
        except self._errors as e:
            raise self._fail("list", prefix, e) from None
        return out


class FsspecBackend:
    """Any other scheme fsspec knows (gcs://, az://, memory://, ...), where its package is installed."""

    def __init__(self, url: str) -> None:
        try:
            import fsspec
        except ImportError:
            raise ConfigError(f"remote {redact(url)}: this scheme needs fsspec: pip install 'vln3d[remote]'") from None
        try:
            self.fs, root = fsspec.core.url_to_fs(url)
        except (ImportError, ValueError) as e:
            raise ConfigError(f"remote.url {redact(url)}: {e}") from None
        self.root, self.where = root.rstrip("/"), redact(url)

    def _path(self, rel: str) -> str:
        return f"{self.root}/{rel}"

    def list(self, prefix: str) -> dict[str, int]:
        root = self.root.lstrip("/") + "/"
        try:
            found = self.fs.find(self._path(prefix), detail=True)
        except FileNotFoundError:
            return {}
        out = {}
        for p, info in found.items():
            q = p.lstrip("/")
            if q.startswith(root) and not q.rsplit("/", 1)[-1].startswith("."):
                out[q[len(root):]] = int(info.get("size") or 0)
        return out

    def read(self, rel: str) -> bytes | None:
        try:
            return self.fs.cat_file(self._path(rel))
        except FileNotFoundError:
            return None

    def download(self, rel: str, dest: Path) -> str | None:
        try:
            with self.fs.open(self._path(rel), "rb") as src:
                return _copy_hashing(src, dest)
        except FileNotFoundError:
            return None

    def upload(self, src: Path, rel: str, expect: str = "") -> None:
        _check(src, expect)
        final = self._path(rel)
        tmp = f"{final.rsplit('/', 1)[0]}/.{uuid.uuid4().hex}.part"
        self.fs.makedirs(final.rsplit("/", 1)[0], exist_ok=True)
        self.fs.put_file(str(src), tmp)
        self.fs.mv(tmp, final)

    def size(self, rel: str) -> int | None:
        try:
            return int(self.fs.info(self._path(rel)).get("size") or 0)
        except FileNotFoundError:
            return None

    def exists(self, rel: str) -> bool:
        return bool(self.fs.exists(self._path(rel)))

    def checksum(self, rel: str) -> str | None:
        return None  # no cheap content hash in general: compared by reading (records) or by size (objects)

    def delete(self, rel: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm_file(self._path(rel))

    def ages(self, prefix: str) -> dict[str, float]:
        root, now, out = self.root.lstrip("/") + "/", time.time(), {}
        try:
            found = self.fs.find(self._path(prefix), detail=True)
        except FileNotFoundError:
            return {}
        for p, info in found.items():
            q = p.lstrip("/")
            when = info.get("mtime") or info.get("created") or info.get("LastModified")
            stamp = when.timestamp() if hasattr(when, "timestamp") else float(when or now)
            if q.startswith(root):
                out[q[len(root):]] = now - stamp
        return out


def open_backend(url: str, endpoint_url: str = "", region: str = "", jobs: int = 8) -> Backend:
    """The backend of ``url`` (checked for credentials first); ``endpoint_url``, ``region`` and
    ``jobs`` (connections) are for S3."""
    check_url(url)
    if jobs < 1:
        raise ConfigError(f"remote.jobs must be at least 1, got {jobs}")
    scheme = urlsplit(url).scheme
    if scheme in ("", "file") or re.match(r"^[A-Za-z]:[\\/]", url):
        path = Path(urlsplit(url).path if scheme == "file" else url).expanduser()
        if path.exists() and not path.is_dir():
            raise ConfigError(f"remote.url {url}: not a folder")
        return DirectoryBackend(path)
    if scheme == "s3":
        return S3Backend(url, endpoint_url, region, jobs)
    return FsspecBackend(url)


def _copy_hashing(src: Any, dest: Path, durable: bool = True) -> str:
    """Copy a readable stream into ``dest`` (fsynced when ``durable``), hashing it on the way; its sha256."""
    h = hashlib.sha256()
    with open(dest, "wb") as f:
        while chunk := src.read(_PART):
            h.update(chunk)
            f.write(chunk)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    return digests.name(h)


def _check(src: Path, expect: str) -> None:
    if expect:
        got = digest_file(src)
        if got != expect:
            raise CorruptObjectError(f"{src} is damaged (its bytes hash to {got}, not {expect}): not sent; "
                                     "run `pipeline verify`")


def _botocore_errors() -> tuple[type[Exception], ...]:
    from botocore import exceptions as bx

    return (bx.BotoCoreError,)


def _absent(e: Exception) -> bool:
    code = str(getattr(e, "response", {}).get("Error", {}).get("Code", ""))
    return code in ("404", "NoSuchKey", "NotFound")


def _describe(e: Exception) -> str:
    """One line for a boto error, with what to do for the usual ones (never a credential)."""
    name = type(e).__name__
    if name in ("NoCredentialsError", "PartialCredentialsError"):
        return ("no S3 credentials found: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (or AWS_PROFILE) in the "
                "environment, or write ~/.aws/credentials")
    if name in ("EndpointConnectionError", "ConnectTimeoutError", "ConnectionClosedError"):
        return f"cannot reach the endpoint ({str(e).split(':', 1)[-1].strip()[:200]}); check remote.endpoint_url"
    err: dict[str, Any] = getattr(e, "response", {}).get("Error", {})
    if err:
        code = err.get("Code", "?")
        hint = {"NoSuchBucket": " (create the bucket first)", "AccessDenied": " (check the credentials' rights)",
                "InvalidAccessKeyId": " (the access key is not known to this service)",
                "SignatureDoesNotMatch": " (the secret key does not match the access key)"}.get(code, "")
        return f"{code}: {err.get('Message', '')}{hint}"
    return f"{name}: {str(e)[:300]}"


def scratch_root(url: str) -> Path:
    """A worker's own store on a machine that shares no filesystem with the driver (one per remote;
    under ``$VLN3D_SCRATCH``, else the temporary folder)."""
    tag = hashlib.sha256(url.encode()).hexdigest()[:16]
    return Path(os.environ.get("VLN3D_SCRATCH", tempfile.gettempdir())) / f"vln3d-worker-{tag}"
