"""The S3 store (boto3): AWS, SeaweedFS, or any S3-compatible server."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import boto3
import botocore.exceptions
from botocore.config import Config

from api_schemas.errors import TransientError
from doppel.storage.base import CHUNK, ObjectInfo, Store, file_sha256

# Errors that mean "the store is not answering right now": worth a retry.
_TRANSIENT = (
    botocore.exceptions.EndpointConnectionError,
    botocore.exceptions.ConnectionClosedError,
    botocore.exceptions.ReadTimeoutError,
    botocore.exceptions.ConnectTimeoutError,
)


class S3Store(Store):
    """Objects in one bucket; the sha256 travels as object metadata."""

    def __init__(
        self,
        *,
        endpoint_url: str | None,
        bucket: str,
        public_endpoint_url: str | None = None,
        region: str,
        access_key: str | None,
        secret_key: str | None,
    ) -> None:
        self.bucket = bucket
        config = Config(
            signature_version="s3v4",
            s3={"addressing_style": "path"},
            retries={"max_attempts": 3, "mode": "standard"},
            connect_timeout=5,
            read_timeout=60,
        )
        creds = {"region_name": region, "aws_access_key_id": access_key,
                 "aws_secret_access_key": secret_key, "config": config}
        self.client = boto3.client("s3", endpoint_url=endpoint_url, **creds)
        # presigning makes no request: a client for the public endpoint only signs URLs
        self.signer = (boto3.client("s3", endpoint_url=public_endpoint_url, **creds)
                       if public_endpoint_url else self.client)
        self._bucket_ready = False

    def _ensure_bucket(self) -> None:
        if self._bucket_ready:
            return
        try:
            self.client.head_bucket(Bucket=self.bucket)
        except botocore.exceptions.ClientError as e:
            if e.response.get("Error", {}).get("Code") in ("404", "NoSuchBucket", "NotFound"):
                self.client.create_bucket(Bucket=self.bucket)
            else:
                raise
        except _TRANSIENT as e:
            raise TransientError(f"object store unreachable: {e}") from e
        self._bucket_ready = True

    def put_file(self, key: str, path: Path, media_type: str) -> ObjectInfo:
        self._ensure_bucket()
        digest = file_sha256(path)
        size = Path(path).stat().st_size
        try:
            self.client.upload_file(
                str(path),
                self.bucket,
                key,
                ExtraArgs={"ContentType": media_type, "Metadata": {"sha256": digest}},
            )
        except (*_TRANSIENT, boto3.exceptions.S3UploadFailedError) as e:
            raise TransientError(f"upload of {key} failed: {e}") from e
        return ObjectInfo(key=key, size=size, sha256=digest, media_type=media_type)

    def get_file(self, key: str, path: Path) -> None:
        self._ensure_bucket()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        try:
            self.client.download_file(self.bucket, key, str(path))
        except botocore.exceptions.ClientError as e:
            if e.response.get("Error", {}).get("Code") in ("404", "NoSuchKey"):
                raise KeyError(key) from e
            raise
        except _TRANSIENT as e:
            raise TransientError(f"download of {key} failed: {e}") from e

    def iter_bytes(self, key: str) -> Iterator[bytes]:
        self._ensure_bucket()
        try:
            body = self.client.get_object(Bucket=self.bucket, Key=key)["Body"]
        except self.client.exceptions.NoSuchKey as e:
            raise KeyError(key) from e
        return iter(lambda: body.read(CHUNK), b"")

    def stat(self, key: str) -> ObjectInfo | None:
        self._ensure_bucket()
        try:
            h = self.client.head_object(Bucket=self.bucket, Key=key)
        except botocore.exceptions.ClientError as e:
            if e.response.get("Error", {}).get("Code") in ("404", "NoSuchKey", "NotFound"):
                return None
            raise
        digest = h.get("Metadata", {}).get("sha256")
        if not digest:  # written by someone else: compute it once
            hh = hashlib.sha256()
            for chunk in self.iter_bytes(key):
                hh.update(chunk)
            digest = hh.hexdigest()
        return ObjectInfo(
            key=key,
            size=int(h["ContentLength"]),
            sha256=digest,
            media_type=h.get("ContentType", "application/octet-stream"),
        )

    def list(self, prefix: str) -> list[ObjectInfo]:
        self._ensure_bucket()
        keys: list[str] = []
        for page in self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=prefix
        ):
            keys.extend(o["Key"] for o in page.get("Contents", []))
        out = [self.stat(k) for k in sorted(keys)]
        return [o for o in out if o is not None]

    def modified(self, prefix: str) -> dict[str, float]:
        self._ensure_bucket()
        out = {}
        for page in self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=prefix
        ):
            out |= {o["Key"]: o["LastModified"].timestamp() for o in page.get("Contents", [])}
        return out

    def delete_prefix(self, prefix: str) -> int:
        self._ensure_bucket()
        n = 0
        for page in self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=prefix
        ):
            objs = [{"Key": o["Key"]} for o in page.get("Contents", [])]
            if objs:
                self.client.delete_objects(Bucket=self.bucket, Delete={"Objects": objs})
                n += len(objs)
        return n

    def ping(self) -> None:
        self._bucket_ready = False
        self._ensure_bucket()

    def presigned_url(self, key: str, expires_s: int, filename: str | None = None) -> str | None:
        params = {"Bucket": self.bucket, "Key": key}
        if filename:
            params["ResponseContentDisposition"] = f'attachment; filename="{filename}"'
        return self.signer.generate_presigned_url(
            "get_object", Params=params, ExpiresIn=int(expires_s)
        )
