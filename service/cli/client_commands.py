"""CLI commands that talk to a running benthic-vpr server over HTTP (``--url``, env BENTHIC_URL)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Annotated, Any

import httpx
import typer
from rich.markup import escape

from service.cli.terminal import FittedProgress, make_console, print_table
from service.client.api import auth_headers, poll_job

console = make_console()
UrlOpt = Annotated[str, typer.Option(envvar="BENTHIC_URL", help="server base URL")]
ApiKeyOpt = Annotated[
    str | None,
    typer.Option(envvar="BENTHIC_API_KEY", help="API key (benthic api-key create); writes need one"),
]
DEFAULT_URL = "http://127.0.0.1:8000"


def client(url: str, api_key: str | None = None) -> httpx.Client:
    return httpx.Client(base_url=url, timeout=600, headers=auth_headers(api_key))


def describe_detail(detail: Any) -> str:
    """An API error's ``detail`` (text, {message, field, ...} or a list of them) as one line."""
    if isinstance(detail, dict):
        return str(detail.get("message", detail))
    if isinstance(detail, list):
        return "; ".join(describe_detail(d) for d in detail)
    return str(detail)


def check(r: httpx.Response) -> Any:
    """The response's JSON (or text); on a 4xx/5xx, print the API's error and exit 1."""
    if r.status_code >= 400:
        try:
            detail = r.json().get("detail")
        except ValueError:
            detail = r.text
        console.print(f"[red]error {r.status_code}[/]: {escape(describe_detail(detail))}")
        raise typer.Exit(1)
    return r.json() if "json" in r.headers.get("content-type", "") else r.text


def wait_for_job(c: httpx.Client, job_id: int, label: str) -> dict[str, Any]:
    """Poll the job with a progress bar that fits the terminal (``label`` should be short)."""
    with FittedProgress(console, len(label)) as bar:
        task = bar.add(label, total=1.0)
        job = poll_job(
            c, job_id, lambda j: bar.update(task, completed=j["progress"], note=j.get("message") or "")
        )
    if job["status"] == "failed":
        console.print(f"[red]job {job_id} failed[/]: {escape(str(job['error']))}")
        raise typer.Exit(1)
    if job["status"] == "cancelled":
        console.print(f"[red]job {job_id} was cancelled[/]: {escape(str(job['message']))}")
        raise typer.Exit(1)
    return job


def fmt(v: Any, pct: bool = False) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{100 * v:.1f}" if pct else f"{v:.3g}"
    return str(v)


ModelNameOpt = Annotated[str | None, typer.Option(help="the model's display name on the leaderboard")]
PaperOpt = Annotated[str | None, typer.Option(help="the model's paper (citation or URL)")]
ToleranceOpt = Annotated[
    float, typer.Option(help="metres: an '@' name's position this close to exactly one view matches it")
]


def _meta_params(
    model_name: str | None, paper: str | None, tolerance: float, size: int | None = None
) -> dict:
    out: dict[str, Any] = {"position_tolerance_m": tolerance}
    for key, value in (("model_name", model_name), ("paper", paper), ("descriptor_size", size)):
        if value is not None:
            out[key] = value
    return out


def _print_names(report: dict[str, Any] | None, what: str) -> None:
    if not report:
        return
    rules = ", ".join(f"{n} by {rule}" for rule, n in report["by_rule"].items() if n)
    err = report.get("max_position_error_m")
    extra = f" (largest position error {err:.3f} m)" if err is not None else ""
    console.print(f"  {what}: {report['matched']} names matched: {rules}{extra}")


def upload_descriptors(
    source: Annotated[
        Path,
        typer.Argument(
            help="VPR-methods-evaluation's log folder (queries_descriptors.npy, database_descriptors.npy, "
            "info.log), or one .npy N×D float32/float16",
            exists=True,
        ),
    ],
    images: Annotated[
        Path | None, typer.Argument(help="with one .npy: its image list, one name per row", exists=True)
    ] = None,
    url: UrlOpt = DEFAULT_URL,
    api_key: ApiKeyOpt = None,
    *,
    model: Annotated[str, typer.Option(help="model name")],
    visit: Annotated[int | None, typer.Option(help="with one .npy: the visit id")] = None,
    query_visit: Annotated[int | None, typer.Option(help="with a log folder: the query visit id")] = None,
    database_visit: Annotated[
        int | None, typer.Option(help="with a log folder: the database visit id")
    ] = None,
    query_images: Annotated[
        Path | None, typer.Option(help="the queries' image list (default: as the log's queries_folder lists)")
    ] = None,
    database_images: Annotated[
        Path | None,
        typer.Option(help="the database's image list (default: as the log's database_folder lists)"),
    ] = None,
    queries_folder: Annotated[
        str | None, typer.Option(help="VPR-methods-evaluation's --queries_folder")
    ] = None,
    database_folder: Annotated[
        str | None, typer.Option(help="VPR-methods-evaluation's --database_folder")
    ] = None,
    model_name: ModelNameOpt = None,
    paper: PaperOpt = None,
    position_tolerance: ToleranceOpt = 0.5,
) -> None:
    """Upload a model's descriptors: a VPR-methods-evaluation log folder as it is (both visits), or
    one visit's .npy with its image list (streamed from disk).

    Image paths are sent unchanged (directory prefixes, '@' names); the server matches them to
    views and says by which rule.
    """
    from service.client.vpr_methods_evaluation import LogFolderError, read_log_folder, upload_log_folder

    params = _meta_params(model_name, paper, position_tolerance)
    if source.is_dir():
        if query_visit is None or database_visit is None:
            console.print("[red]error[/]: a log folder needs --query-visit and --database-visit")
            raise typer.Exit(2)
        try:
            run = read_log_folder(
                source,
                query_images=query_images,
                database_images=database_images,
                queries_folder=queries_folder,
                database_folder=database_folder,
            )
        except LogFolderError as exc:
            console.print(f"[red]error[/]: {exc}")
            raise typer.Exit(1) from None
        with client(url, api_key) as c:
            answers = upload_log_folder(
                c, run, model=model, query_visit=query_visit, database_visit=database_visit, params=params
            )
        for role, r in answers.items():
            out = check(r)
            console.print(
                f"[green]stored[/] {out['count']} × {out['dim']} {out['dtype']} {role} descriptors for visit "
                f"{out['visit_id']}, model {model!r}" + (" (replaced)" if out["replaced"] else "")
            )
            _print_names(out.get("names"), "images")
        return
    if images is None or visit is None:
        console.print("[red]error[/]: one .npy needs its image list and --visit")
        raise typer.Exit(2)
    with client(url, api_key) as c, source.open("rb") as fd, images.open("rb") as fi:
        out = check(
            c.put(
                f"/v1/visits/{visit}/descriptors/{model}",
                params=params,
                files={
                    "descriptors": (source.name, fd, "application/octet-stream"),
                    "images": (images.name, fi, "text/plain"),
                },
            )
        )
    console.print(
        f"[green]stored[/] {out['count']} × {out['dim']} {out['dtype']} descriptors for visit {visit}, "
        f"model {model!r}" + (" (replaced)" if out["replaced"] else "")
    )
    _print_names(out.get("names"), "images")


def upload_predictions(
    predictions: Annotated[
        Path, typer.Argument(help=".npy Q×K integer database indices, best first", exists=True)
    ],
    url: UrlOpt = DEFAULT_URL,
    api_key: ApiKeyOpt = None,
    *,
    model: Annotated[str, typer.Option(help="model (pipeline) name")],
    query_visit: Annotated[int, typer.Option(help="query visit id")],
    database_visit: Annotated[int, typer.Option(help="database visit id")],
    query_images: Annotated[Path | None, typer.Option(help="the rows' image list", exists=True)] = None,
    database_images: Annotated[
        Path | None, typer.Option(help="the image list the indices point into", exists=True)
    ] = None,
    log_folder: Annotated[
        Path | None,
        typer.Option(help="take both image lists from a VPR-methods-evaluation log folder (its info.log)"),
    ] = None,
    model_name: ModelNameOpt = None,
    paper: PaperOpt = None,
    descriptor_size: Annotated[int | None, typer.Option(help="global descriptor dimension, if any")] = None,
    position_tolerance: ToleranceOpt = 0.5,
) -> None:
    """Upload ranked predictions of a re-ranking pipeline for a visit pair (instead of descriptors).

    Without image lists, rows and indices follow the visits' views as GET /v1/visits/{id}/views
    lists them.
    """
    from service.client.vpr_methods_evaluation import LogFolderError, image_lists
    from service.client.vpr_methods_evaluation import upload_predictions as put

    q_names = d_names = None
    try:
        if log_folder is not None:
            q_names, d_names = image_lists(
                log_folder, query_images=query_images, database_images=database_images
            )
        elif query_images is not None and database_images is not None:
            q_names, d_names = image_lists(None, query_images=query_images, database_images=database_images)
        elif query_images is not None or database_images is not None:
            raise LogFolderError("give both --query-images and --database-images, or neither")
    except LogFolderError as exc:
        console.print(f"[red]error[/]: {exc}")
        raise typer.Exit(1) from None
    with client(url, api_key) as c:
        out = check(
            put(
                c,
                predictions,
                model=model,
                query_visit=query_visit,
                database_visit=database_visit,
                query_images=q_names,
                database_images=d_names,
                params=_meta_params(model_name, paper, position_tolerance, descriptor_size),
            )
        )
    console.print(
        f"[green]stored[/] predictions of {out['queries']} queries × {out['k']} for visit pair "
        f"{query_visit}/{database_visit}, model {model!r}" + (" (replaced)" if out["replaced"] else "")
    )
    _print_names(out.get("query_images"), "query_images")
    _print_names(out.get("database_images"), "database_images")


def recall(
    url: UrlOpt = DEFAULT_URL,
    api_key: ApiKeyOpt = None,
    *,
    query: Annotated[int, typer.Option(help="query visit id")],
    db: Annotated[int, typer.Option(help="database visit id")],
    model: Annotated[str, typer.Option(help="model name")],
    k: Annotated[str, typer.Option(help="rank cutoffs")] = "1,5,10,20",
    ground_truth: Annotated[str, typer.Option(help="footprint or location")] = "footprint",
    min_iou: float = 0.07,
    max_distance: Annotated[float | None, typer.Option(help="location radius (m)")] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="also write the table as CSV")] = None,
    wide: Annotated[
        bool, typer.Option("--wide", help="print the table whole, wider than the terminal")
    ] = False,
) -> None:
    """Recall@K, IR-Recall@K and mAP@K for one visit pair, as a table."""
    params: dict[str, Any] = {"model": model, "k": k, "ground_truth": ground_truth, "min_iou": min_iou}
    if max_distance is not None:
        params["max_distance"] = max_distance
    with client(url, api_key) as c:
        r = check(c.get(f"/v1/visit-pairs/{query}/{db}/recall", params=params))
    columns = ["K", "Recall@K %", "all-queries R@K %", "IR-Recall@K %", "mAP@K %"]
    rows = []
    for kk in r["k"]:
        key = str(kk)
        row = [key, r["recall"][key], r["recall_all_queries"][key], r["ir_recall"][key], r["map_at_k"][key]]
        rows.append(row)
    print_table(
        console,
        f"{model}: query visit {query} vs database visit {db} ({ground_truth} ground truth)",
        columns,
        [[row[0], *(fmt(v, pct=True) for v in row[1:])] for row in rows],
        keep=1,
        left=0,
        wide=wide,
    )
    thr = f", distance threshold {r['distance_threshold']:.3f} m" if r.get("distance_threshold") else ""
    console.print(
        f"{r['valid_queries']} valid of {r['queries']} queries, {r['links']} links, ALQ {fmt(r['alq'])}{thr}"
    )
    if csv_out:
        with csv_out.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["k", "recall", "recall_all_queries", "ir_recall", "map_at_k"])
            w.writerows(rows)
        console.print(f"wrote {csv_out}")


def benchmark(
    url: UrlOpt = DEFAULT_URL,
    api_key: ApiKeyOpt = None,
    *,
    site: Annotated[int, typer.Option(help="site id")],
    model: Annotated[str, typer.Option(help="model name(s), comma-separated")],
    k: Annotated[str, typer.Option(help="rank cutoffs")] = "1,10",
    ground_truth: str = "footprint",
    min_iou: float = 0.07,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="also write the rows as CSV")] = None,
    wide: Annotated[
        bool, typer.Option("--wide", help="print the table whole, wider than the terminal")
    ] = False,
) -> None:
    """Every temporal visit pair × model with R@K and IR@K, and the site mean (a table wider than
    the terminal is split into parts that repeat the model and visits; --wide prints it whole)."""
    params = {"model": model, "k": k, "ground_truth": ground_truth, "min_iou": min_iou}
    with client(url, api_key) as c:
        b = check(c.get(f"/v1/sites/{site}/benchmark", params=params))
        if csv_out:
            csv_out.write_text(check(c.get(f"/v1/sites/{site}/benchmark", params=params | {"format": "csv"})))
    print_benchmark(b, wide=wide)
    if csv_out:
        console.print(f"wrote {csv_out}")


def print_benchmark(b: dict[str, Any], title: str | None = None, wide: bool = False) -> None:
    ks = b["ks"]
    columns = [
        "model",
        "visits (db → query)",
        "years",
        *[f"R@{k} %" for k in ks],
        *[f"IR@{k} %" for k in ks],
        "valid / queries",
        "ALQ",
    ]
    rows = []
    for r in b["rows"]:
        rows.append(
            [
                escape(r["model"]),
                f"{r['db_visit']} → {r['query_visit']}",
                f"{r['revisit_years']:.1f}",
                *(fmt(r["recall"].get(str(k)), True) for k in ks),
                *(fmt(r["ir_recall"].get(str(k)), True) for k in ks),
                f"{r['valid_queries']} / {r['queries']}" if r["queries"] is not None else r["status"],
                fmt(r["alq"]),
            ]
        )
    for m, means in b["means"].items():
        rows.append(
            [
                f"[bold]{escape(m)}[/]",
                "[bold]site mean[/]",
                "",
                *(fmt(means["recall"].get(str(k)), True) for k in ks),
                *(fmt(means["ir_recall"].get(str(k)), True) for k in ks),
                "",
                "",
            ]
        )
    print_table(
        console,
        title or f"site {b['site_id']} benchmark ({b['ground_truth']} ground truth)",
        columns,
        rows,
        keep=2,
        wide=wide,
    )
