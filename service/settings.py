"""Service settings, read once from the environment (prefix ``BENTHIC_``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from service.evaluation.index_spec import parse_index_setting

PROJECT_ROOT = Path(__file__).resolve().parent.parent


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="BENTHIC_", extra="ignore")

    database_url: str | None = Field(
        default=None, description="SQLAlchemy URL; unset: the embedded PostGIS cluster under .benthic/"
    )
    home: Path = Field(default=PROJECT_ROOT / ".benthic", description="embedded cluster and data root")
    data_dir: Path | None = Field(
        default=None, description="descriptor vectors and indexes (default home/data)"
    )
    default_min_iou: float = 0.07
    stored_min_iou: float = Field(
        default=0.0, description="links with IoU above this are materialised; queries may filter above it"
    )
    link_candidates: Literal["memory", "gist"] = Field(
        default="memory",
        description="candidate pairs for linking: an in-memory STRtree of exact bounding boxes, or the GiST index",
    )
    faiss_index: str = Field(
        default="Flat",
        description="database index of VPR searches: Flat (exact, the default), a preset (ivf-flat, hnsw, "
        "ivf-pq) or a FAISS index_factory string, optionally followed by ';name=value,...' search "
        "parameters (nprobe, efSearch, k_factor_rf; nlist for the IVF presets); "
        "service/evaluation/index_spec.py",
    )
    response_cache_bytes: int = Field(
        default=512 * 1024**2, description="memory for rendered link and recall bodies (per API process)"
    )
    job_stall_seconds: float = Field(
        default=6.0,
        description="a running job whose worker sent no heartbeat this long is retried by another",
    )
    job_statement_timeout_s: float = Field(
        default=0.0, description="statement timeout inside a linking job's transaction (0: none)"
    )
    read_statement_timeout_s: float = Field(
        default=30.0,
        ge=0.0,
        description="statement timeout of an OGC API read (items, a feature, a tile) or a Squidle+ /api read; 0: none",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="origins allowed to call the API from a browser (JSON list or comma-separated); empty: CORS off",
    )
    import_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="hosts a Squidle+ import may fetch from: names, or *.domain for its subdomains (JSON list "
        "or comma-separated); empty: any host. Set it on a shared server, so a write key cannot make the "
        "server fetch internal addresses",
    )
    delete_wait_s: float = Field(
        default=30.0, description="how long a deletion waits for a cancelled job's transaction to end"
    )
    public_read: bool = Field(
        default=True, description="anonymous GET is allowed; false: every request needs an API key"
    )
    max_json_bytes: int = Field(
        default=512 * 1024**2,
        gt=0,
        description="limit of a JSON views or pose-alignment body (413 once passed)",
    )
    max_file_bytes: int = Field(
        default=2 * 1024**3,
        gt=0,
        description="limit of a file upload body: a survey file, descriptors, a point cloud (413 once passed)",
    )
    max_body_bytes: int = Field(
        default=1024**2,
        gt=0,
        description="limit of any other request body (sites, visits, fusion parameters)",
    )
    secret_key: SecretStr | None = Field(
        default=None,
        description="seals the credentials a job needs (a Squidle+ import's remote API key) while it runs; "
        "give the API and every worker the same long random value. Unset: a random key per process, so only "
        "the in-process worker of the API that accepted such a job can run it",
    )
    test_pause_after_footprints_s: float = Field(
        default=0.0, description="test hook: sleep after storing footprints (to kill a worker mid-job)"
    )

    @field_validator("faiss_index")
    @classmethod
    def _faiss_index(cls, v: str) -> str:
        parse_index_setting(v)  # ValueError: the settings refuse to load
        return v.strip()

    @field_validator("cors_origins", "import_hosts", mode="before")
    @classmethod
    def _text_list(cls, v: object) -> object:
        if isinstance(v, str):
            v = v.strip()
            if v.startswith("["):
                return json.loads(v)
            return [o.strip() for o in v.split(",") if o.strip()]
        return v

    @property
    def resolved_data_dir(self) -> Path:
        return self.data_dir if self.data_dir is not None else self.home / "data"
