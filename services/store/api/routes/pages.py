"""``GET /``: a small HTML page listing the manifolds, their metrics and figures."""

from __future__ import annotations

from html import escape

from fastapi import APIRouter
from fastapi.responses import HTMLResponse

from services.store import crud
from services.store.api.deps import SessionDep

router = APIRouter(tags=["pages"])

STYLE = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.3em .6em;vertical-align:top}
th{background:#f3f3f3}img{max-width:420px}code{font-size:90%}
"""


@router.get(
    "/",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {}}, "description": "HTML page"}},
)
def index(session: SessionDep) -> HTMLResponse:
    """Every manifold (latest version) with its metrics and figures."""
    rows, total = crud.list_latest(session, offset=0, limit=500)
    body = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        "<title>Manipulation manifolds: store</title>",
        f"<style>{STYLE}</style></head><body>",
        "<h1>Manipulation manifolds</h1>",
        f"<p>{total} manifold(s). API: <a href='/docs'>/docs</a>, "
        "<a href='/openapi.json'>/openapi.json</a>. "
        "The hand live: <a href='/live'>/live</a>.</p>",
    ]
    if rows:
        body.append(
            "<table><tr><th>name</th><th>version</th><th>task / method</th>"
            "<th>samples</th><th>metrics</th><th>figures</th></tr>"
        )
        for row, versions in rows:
            name = escape(row.manifold.name)
            base = f"/manifolds/{name}"
            metrics = "<br>".join(
                f"<code>{escape(str(k))}</code> = {float(v):.4g}" for k, v in row.metrics.items()
            )
            body.append(
                f"<tr><td><a href='{base}?arrays=false'>{name}</a></td>"
                f"<td>v{row.version} (of {escape(', '.join(map(str, versions)))})</td>"
                f"<td>{escape(row.task)} / {escape(row.method)}</td>"
                f"<td>{row.n_samples} ({row.latent_dim}-D latent, {row.posture_dim}-D)</td>"
                f"<td>{metrics or '&mdash;'}</td>"
                f"<td><a href='{base}/figures/latent.png'><img loading='lazy' alt='latent' "
                f"src='{base}/figures/latent.png?version={row.version}'></a><br>"
                f"<a href='{base}/figures/grid.png?version={row.version}'>posture grid "
                "(Fig. 4)</a></td></tr>"
            )
        body.append("</table>")
    else:
        body.append("<p>No manifolds yet: the trainer uploads them (POST /manifolds).</p>")
    body.append("</body></html>")
    return HTMLResponse("".join(body))
