"""A small client of the store's REST API (used by the trainer and the controller).

::

    with StoreClient() as store:                 # MM_STORE_URL, MM_STORE_TOKEN
        created = store.upload("cap", manifold, task="cap-turning", method="paper")
        postures = store.evaluate("cap", [[0.3, 2.5]])
        latent, residuals = store.project("cap", postures)
        manifold, version = store.load_manifold("cap")  # a shared.manifold.Manifold

Every failure raises a :class:`StoreError` subclass whose message says what to
fix: :class:`StoreUnavailable` (cannot connect), :class:`StoreNotFound` (404),
:class:`StoreAuthError` (401), :class:`StoreRequestError` (422 and other 4xx),
:class:`StoreServerError` (5xx).
"""

from __future__ import annotations

import logging
import time
import uuid
from typing import Any

import httpx
import numpy as np

from shared.errors import ManifoldsError
from shared.keys import DEFAULT_TASK
from shared.settings import StoreClientSettings

__all__ = [
    "StoreAuthError",
    "StoreClient",
    "StoreError",
    "StoreNotFound",
    "StoreRequestError",
    "StoreServerError",
    "StoreUnavailable",
]


log = logging.getLogger("mm.store_client")

#: Answers after which an upload is sent again (with the same Idempotency-Key).
RETRY_STATUSES = frozenset({502, 503, 504})


class StoreError(ManifoldsError, RuntimeError):
    """Any failure talking to the store; ``status`` is the HTTP status (None if none)."""

    def __init__(self, message: str, status: int | None = None, detail: Any = None):
        super().__init__(message)
        self.status = status
        self.detail = detail


class StoreUnavailable(StoreError):
    """The store did not answer (not running, wrong MM_STORE_URL, timeout)."""


class StoreNotFound(StoreError):
    """No manifold of that name, or no such version (404)."""


class StoreAuthError(StoreError):
    """The store refused the token (401): set MM_STORE_TOKEN to the store's token."""


class StoreRequestError(StoreError):
    """The store rejected the request (422, 413, 409, ...)."""


class StoreServerError(StoreError):
    """The store failed (5xx), e.g. a stored array that fails its checksum."""


def _detail_text(detail: Any) -> str:
    if isinstance(detail, list):
        parts = []
        for err in detail[:3]:
            if isinstance(err, dict):
                loc = ".".join(str(p) for p in err.get("loc", ()))
                parts.append(f"{loc}: {err.get('msg')}" if loc else str(err.get("msg")))
            else:
                parts.append(str(err))
        return "; ".join(parts)
    return str(detail)


class StoreClient:
    """Synchronous client; a context manager (or call :meth:`close`)."""

    def __init__(
        self,
        settings: StoreClientSettings | None = None,
        *,
        url: str | None = None,
        token: str | None = None,
        timeout_s: float | None = None,
        transport: httpx.BaseTransport | None = None,
    ):
        settings = settings or StoreClientSettings()
        self.settings = settings
        self.url = (url or settings.url).rstrip("/")
        self.token = token if token is not None else settings.token
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        self._http = httpx.Client(
            base_url=self.url,
            headers=headers,
            timeout=timeout_s or settings.timeout_s,
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> StoreClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- plumbing -------------------------------------------------------------------
    def _request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        try:
            response = self._http.request(method, path, **kw)
        except httpx.TimeoutException as exc:
            raise StoreUnavailable(
                f"the store at MM_STORE_URL={self.url} did not answer {method} {path} in time: {exc}"
            ) from None
        except httpx.TransportError as exc:
            raise StoreUnavailable(
                f"cannot reach the store at MM_STORE_URL={self.url} "
                f"(is `python -m services.store` running?): {exc}"
            ) from None
        if response.is_success:
            return response
        try:
            detail = response.json().get("detail")
        except (ValueError, AttributeError):
            detail = response.text[:300]
        text = f"store: {method} {path} -> {response.status_code}: {_detail_text(detail)}"
        status = response.status_code
        if status == 404:
            raise StoreNotFound(text, status, detail)
        if status == 401:
            hint = "" if self.token else " (MM_STORE_TOKEN is not set)"
            raise StoreAuthError(text + hint, status, detail)
        if status >= 500:
            raise StoreServerError(text, status, detail)
        raise StoreRequestError(text, status, detail)

    @staticmethod
    def _version(version: int | None) -> dict[str, int]:
        return {} if version is None else {"version": int(version)}

    # --- reading ------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return self._request("GET", "/healthz").json()

    def list(self, *, task: str | None = None, offset: int = 0, limit: int = 50) -> dict[str, Any]:
        """One page: ``{"items": [...], "total", "offset", "limit"}``."""
        params: dict[str, Any] = {"offset": offset, "limit": limit}
        if task is not None:
            params["task"] = task
        return self._request("GET", "/manifolds", params=params).json()

    def get(self, name: str, version: int | None = None, *, arrays: bool = True) -> dict[str, Any]:
        """A version as JSON (``latent``/``postures`` lists unless ``arrays=False``)."""
        params = {**self._version(version), "arrays": str(arrays).lower()}
        return self._request("GET", f"/manifolds/{name}", params=params).json()

    def download_model(self, name: str, version: int | None = None) -> bytes:
        """The serialised model file (``UKR.to_bytes()``, .npz)."""
        return self._request(
            "GET",
            f"/manifolds/{name}",
            params=self._version(version),
            headers={"Accept": "application/octet-stream"},
        ).content

    def document(self, name: str, version: int | None = None) -> dict[str, Any]:
        """The model document exactly as uploaded (``UKR.to_dict()`` / ``Manifold.to_dict()``)."""
        return self._request(
            "GET", f"/manifolds/{name}/document", params=self._version(version)
        ).json()

    def load_manifold(self, name: str, version: int | None = None) -> tuple[Any, int]:
        """``(Manifold, version)``: the version (default the latest) rebuilt from its document,
        conventions and all, exactly as the trainer built it."""
        from shared.manifold import Manifold

        if version is None:
            version = int(self.get(name, arrays=False)["version"])
        return Manifold.from_dict(self.document(name, version)), int(version)

    def figure(self, name: str, kind: str = "latent", version: int | None = None) -> bytes:
        """PNG bytes of ``latent`` (Fig. 3) or ``grid`` (Fig. 4)."""
        if kind not in ("latent", "grid"):
            raise ValueError(f"figure kind must be 'latent' or 'grid', got {kind!r}")
        return self._request(
            "GET", f"/manifolds/{name}/figures/{kind}.png", params=self._version(version)
        ).content

    # --- computing -----------------------------------------------------------------------
    def evaluate(self, name: str, latent: Any, version: int | None = None) -> np.ndarray:
        """Postures (m, D) at latent points (m, q)."""
        X = np.atleast_2d(np.asarray(latent, dtype=np.float64))
        body = self._request(
            "POST",
            f"/manifolds/{name}/evaluate",
            params=self._version(version),
            json={"latent": X.tolist()},
        ).json()
        return np.asarray(body["postures"], dtype=np.float64)

    def project(
        self, name: str, postures: Any, version: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(latent (m, q), residuals (m,)) of postures (m, D)."""
        Y = np.atleast_2d(np.asarray(postures, dtype=np.float64))
        body = self._request(
            "POST",
            f"/manifolds/{name}/project",
            params=self._version(version),
            json={"postures": Y.tolist()},
        ).json()
        return (
            np.asarray(body["latent"], dtype=np.float64),
            np.asarray(body["residuals"], dtype=np.float64),
        )

    def trajectory(
        self,
        name: str,
        *,
        radius: float | None = None,
        steps: int = 100,
        version: int | None = None,
    ) -> dict[str, Any]:
        """One movement cycle at a fixed radius; ``latent``/``postures`` as numpy arrays."""
        params: dict[str, Any] = {"steps": int(steps), **self._version(version)}
        if radius is not None:
            params["radius"] = float(radius)
        body = self._request("GET", f"/manifolds/{name}/trajectory", params=params).json()
        for key in ("time", "latent", "postures"):
            body[key] = np.asarray(body[key], dtype=np.float64)
        return body

    # --- writing -------------------------------------------------------------------------
    def upload(
        self,
        name: str,
        model: Any,
        *,
        task: str = DEFAULT_TASK,
        method: str = "paper",
        metrics: dict[str, float] | None = None,
        idempotency_key: str | None = None,
        attempts: int | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Store ``model`` (a fitted UKR or its ``to_dict()``) as the next version of ``name``.

        Returns ``{"name", "version", "task", "method", "created_at", "replayed"}``.
        Every attempt carries one ``Idempotency-Key`` (``idempotency_key`` or a new UUID):
        when an answer is lost (a timeout, a dropped connection, a 502/503/504) the upload
        is sent again, and the store answers with the version the first attempt stored
        (``replayed``: True) instead of storing a second one. ``attempts`` (default
        MM_STORE_UPLOAD_ATTEMPTS) bounds the tries, with a backoff of 0.25, 0.5, 1 ... s.
        """
        document = model if isinstance(model, dict) else model.to_dict()
        body = {
            "name": name,
            "task": task,
            "method": method,
            "model": document,
            "metrics": {k: float(v) for k, v in (metrics or {}).items()},
        }
        key = idempotency_key or str(uuid.uuid4())
        attempts = attempts or self.settings.upload_attempts
        timeout = timeout_s or self.settings.upload_timeout_s
        for attempt in range(1, attempts + 1):
            try:
                response = self._request(
                    "POST",
                    "/manifolds",
                    json=body,
                    headers={"Idempotency-Key": key},
                    timeout=timeout,
                )
            except (StoreUnavailable, StoreServerError) as exc:
                retry = isinstance(exc, StoreUnavailable) or exc.status in RETRY_STATUSES
                if not retry or attempt == attempts:
                    raise type(exc)(
                        f"{exc} (upload of {name!r} with Idempotency-Key {key}: {attempt} "
                        "attempt(s); a version may be stored: retry with the same key to learn)",
                        exc.status,
                        exc.detail,
                    ) from None
                log.warning("upload of %r, attempt %d of %d: %s; retrying with the same "
                            "Idempotency-Key", name, attempt, attempts, exc)  # fmt: skip
                time.sleep(min(0.25 * 2 ** (attempt - 1), 5.0))
                continue
            created = response.json()
            created["replayed"] = response.status_code == 200
            created["idempotency_key"] = key
            return created
        raise AssertionError("unreachable")

    def delete_version(self, name: str, version: int) -> None:
        self._request("DELETE", f"/manifolds/{name}/versions/{int(version)}")
