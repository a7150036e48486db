"""Relational schema (SQLAlchemy 2 declarative). Migrations in migrations/ create exactly this.

Every table that grows with data carries ``site_id`` and has it in its primary key, and every
link query joins on it, so the schema can be distributed by site (Citus
``create_distributed_table(<table>, 'site_id')``). ``sites`` and ``visits`` stay small.
"""

from __future__ import annotations

import datetime as dt

from geoalchemy2 import Geometry
from sqlalchemy import (
    BigInteger,
    Boolean,
    CheckConstraint,
    Date,
    DateTime,
    Float,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    func,
    text,
)
from sqlalchemy.dialects.postgresql import ARRAY, JSON, JSONB
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


class Base(DeclarativeBase):
    pass


class Site(Base):
    __tablename__ = "sites"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str | None] = mapped_column(Text)
    origin_lat: Mapped[float | None] = mapped_column(Float)  # local NED frame reference point
    origin_lon: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class Visit(Base):
    __tablename__ = "visits"
    __table_args__ = (
        UniqueConstraint("site_id", "name"),
        UniqueConstraint("site_id", "id"),
        UniqueConstraint("site_id", "key"),  # migration 0010
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    date: Mapped[dt.date] = mapped_column(Date)
    camera_width: Mapped[int] = mapped_column(Integer)
    camera_height: Mapped[int] = mapped_column(Integer)
    fx: Mapped[float] = mapped_column(Float)
    fy: Mapped[float] = mapped_column(Float)
    cx: Mapped[float] = mapped_column(Float)
    cy: Mapped[float] = mapped_column(Float)
    r_vc: Mapped[list[float]] = mapped_column(ARRAY(Float))  # camera-to-vehicle rotation, row-major
    t_vc: Mapped[list[float]] = mapped_column(ARRAY(Float))
    content_version: Mapped[int] = mapped_column(BigInteger, server_default="0")  # grows with view changes
    linked_version: Mapped[int | None] = mapped_column(BigInteger)  # the version footprints/links are of
    source_format: Mapped[str | None] = mapped_column(Text)  # format of the last survey file (0008)
    source_meta: Mapped[dict | None] = mapped_column(JSON)  # that file's header, layout, decimals
    created_by: Mapped[str | None] = mapped_column(String(100))  # name of the API key that made it
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    # portal identifiers (a Squidle+ deployment), optional (migration 0010)
    key: Mapped[str | None] = mapped_column(Text)
    platform: Mapped[str | None] = mapped_column(Text)
    campaign_key: Mapped[str | None] = mapped_column(Text)
    campaign_name: Mapped[str | None] = mapped_column(Text)
    external_id: Mapped[str | None] = mapped_column(Text)


class View(Base):
    __tablename__ = "views"
    __table_args__ = (
        UniqueConstraint("site_id", "visit_id", "image"),
        UniqueConstraint("site_id", "visit_id", "key"),  # a media key names one view of a visit (0010)
        # no foreign key to visits (0018): the locks keep a view from outliving its visit
        Index("views_visit_idx", "visit_id"),
        Index(  # camera positions as points, for bbox selections (migrations 0005, 0015)
            "views_camera_spgist",
            text("ST_SetSRID(ST_MakePoint(lon, lat), 4326)"),
            postgresql_using="spgist",
        ),
        Index("views_id_idx", "id"),  # a view by id alone, for the Squidle+-style /api (0010)
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=True)
    visit_id: Mapped[int] = mapped_column(Integer)
    image: Mapped[str] = mapped_column(Text)
    timestamp: Mapped[float | None] = mapped_column(Float)  # seconds since the Unix epoch
    lat: Mapped[float] = mapped_column(Float)
    lon: Mapped[float] = mapped_column(Float)
    depth: Mapped[float] = mapped_column(Float)
    roll: Mapped[float] = mapped_column(Float)
    pitch: Mapped[float] = mapped_column(Float)
    heading: Mapped[float] = mapped_column(Float)
    altitude: Mapped[float | None] = mapped_column(Float)
    corner_ranges: Mapped[list[float] | None] = mapped_column(ARRAY(Float))  # TL, TR, BR, BL
    rotation_local_camera: Mapped[list[float] | None] = mapped_column(ARRAY(Float))  # R_lc row-major
    footprint_given: Mapped[list[float] | None] = mapped_column(ARRAY(Float))  # lon,lat × 4 from source
    north: Mapped[float] = mapped_column(Float)  # camera position in the site's local frame, metres
    east: Mapped[float] = mapped_column(Float)
    # portal identifiers (a Squidle+ media item), optional (migration 0010)
    key: Mapped[str | None] = mapped_column(Text)
    url: Mapped[str | None] = mapped_column(Text)
    thumbnail_url: Mapped[str | None] = mapped_column(Text)
    external_id: Mapped[str | None] = mapped_column(Text)
    source: Mapped[dict | None] = mapped_column(JSON)  # the file's own unused fields; json keeps -0.0


class Footprint(Base):
    __tablename__ = "footprints"
    __table_args__ = (
        Index("footprints_geom_gist", "geom", postgresql_using="gist"),
        Index("footprints_visit_idx", "visit_id"),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    view_id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    visit_id: Mapped[int] = mapped_column(Integer)
    geom = mapped_column(Geometry("POLYGON", srid=4326, spatial_index=False), nullable=False)
    area_m2: Mapped[float] = mapped_column(Float)
    width_m: Mapped[float] = mapped_column(Float)
    range_source: Mapped[str] = mapped_column(String(16))
    corner_ranges: Mapped[list[float] | None] = mapped_column(ARRAY(Float))


class LinkBlock(Base):
    """A page's worth of footprint links of an unordered visit pair (``visit_a < visit_b``) in
    (view_a, view_b) order, as bytes (service/db/link_blocks.py). The ``links`` view (migration
    0019) shows them as one row per link; ``toast_tuple_target = 8160`` keeps blocks in line."""

    __tablename__ = "link_blocks"
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_a: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_b: Mapped[int] = mapped_column(Integer, primary_key=True)
    block: Mapped[int] = mapped_column(Integer, primary_key=True)
    view_a0: Mapped[int] = mapped_column(BigInteger)  # first view_a of the block
    view_a1: Mapped[int] = mapped_column(BigInteger)  # last view_a
    view_b0: Mapped[int] = mapped_column(BigInteger)  # smallest view_b
    view_b1: Mapped[int] = mapped_column(BigInteger)  # largest view_b
    n: Mapped[int] = mapped_column(Integer)
    max_distance_m: Mapped[float] = mapped_column(Float)
    views_twkb: Mapped[bytes] = mapped_column(LargeBinary)  # (view_a, view_b) as a TWKB multipoint
    iou_distance: Mapped[bytes] = mapped_column(LargeBinary)  # IoU, horizontal camera distance: doubles


class LinkPair(Base):
    """Which visit pairs have materialised links, and from which footprint generation."""

    __tablename__ = "link_pairs"
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_a: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_b: Mapped[int] = mapped_column(Integer, primary_key=True)
    n_links: Mapped[int] = mapped_column(Integer)
    stored_min_iou: Mapped[float] = mapped_column(Float)
    summary: Mapped[dict | None] = mapped_column(JSONB)  # stats parts at the default min_iou
    computed_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class VisitCoverage(Base):
    """Union of a visit's footprints: WGS84 for clients, site-frame metres (WKB) for areas."""

    __tablename__ = "visit_coverage"
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_id: Mapped[int] = mapped_column(ForeignKey("visits.id", ondelete="CASCADE"), primary_key=True)
    geom = mapped_column(Geometry("MULTIPOLYGON", srid=4326, spatial_index=False), nullable=False)
    local_wkb: Mapped[bytes] = mapped_column(LargeBinary)
    area_m2: Mapped[float] = mapped_column(Float)
    footprints: Mapped[int] = mapped_column(Integer)
    views: Mapped[int | None] = mapped_column(Integer)  # the visit's summary when its footprints were made
    altitude_sum: Mapped[float | None] = mapped_column(Float)
    altitudes: Mapped[int | None] = mapped_column(Integer)  # views with an altitude
    width_sum: Mapped[float | None] = mapped_column(Float)
    computed_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class Job(Base):
    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    site_id: Mapped[int | None] = mapped_column(Integer, index=True)
    visit_id: Mapped[int | None] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(40))
    status: Mapped[str] = mapped_column(String(16), server_default="queued")
    progress: Mapped[float] = mapped_column(Float, server_default="0")
    message: Mapped[str | None] = mapped_column(Text)
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer, server_default="0")
    params: Mapped[dict | None] = mapped_column(JSONB)
    result: Mapped[dict | None] = mapped_column(JSONB)
    procrastinate_job_id: Mapped[int | None] = mapped_column(BigInteger)
    created_by: Mapped[str | None] = mapped_column(String(100))  # name of the API key that made it
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    started_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))


class JobSecret(Base):
    """A credential one job needs (a remote API key), sealed with the service's secret key and
    deleted when the job ends (service/pipelines/credentials.py)."""

    __tablename__ = "job_secrets"
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    sealed: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class DescriptorSet(Base):
    __tablename__ = "descriptor_sets"
    __table_args__ = (UniqueConstraint("site_id", "visit_id", "model"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(Integer)
    visit_id: Mapped[int] = mapped_column(ForeignKey("visits.id", ondelete="CASCADE"))
    model: Mapped[str] = mapped_column(String(100))
    dim: Mapped[int] = mapped_column(Integer)
    count: Mapped[int] = mapped_column(Integer)
    dtype: Mapped[str] = mapped_column(String(16))
    path: Mapped[str] = mapped_column(Text)  # relative to the data directory
    version: Mapped[str] = mapped_column(String(64))
    uploaded_by: Mapped[str | None] = mapped_column(String(100))  # name of the API key that made it
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class SeafloorModelRow(Base):
    """A site's gridded seafloor model (``service.geometry.seafloor``), rebuilt when its visits change."""

    __tablename__ = "seafloor_models"
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), primary_key=True)
    cell_m: Mapped[float] = mapped_column(Float)
    max_gap_m: Mapped[float] = mapped_column(Float)
    rows: Mapped[int] = mapped_column(Integer)
    cols: Mapped[int] = mapped_column(Integer)
    points: Mapped[int] = mapped_column(Integer)
    views: Mapped[int] = mapped_column(Integer)
    modelled_area_m2: Mapped[float] = mapped_column(Float)
    visit_versions: Mapped[dict] = mapped_column(JSONB)  # visit id -> content_version built from
    metadata_: Mapped[dict] = mapped_column("metadata", JSONB)  # seafloor_metadata() of the model
    model: Mapped[bytes] = mapped_column(LargeBinary)  # SeafloorModel.to_npz()
    job_id: Mapped[int | None] = mapped_column(BigInteger)
    built_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class Plan(Base):
    """A what-if survey plan of a site (small, like ``visits``: it maps a plan id to its site)."""

    __tablename__ = "plans"
    __table_args__ = (UniqueConstraint("site_id", "id"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    name: Mapped[str | None] = mapped_column(String(200))
    request: Mapped[dict] = mapped_column(JSONB)
    camera: Mapped[dict] = mapped_column(JSONB)
    camera_to_vehicle: Mapped[dict] = mapped_column(JSONB)
    altitude_m: Mapped[float] = mapped_column(Float)
    image_spacing_m: Mapped[float] = mapped_column(Float)
    views: Mapped[int] = mapped_column(Integer)
    modelled_views: Mapped[int] = mapped_column(Integer)
    unmodelled_by_reason: Mapped[dict] = mapped_column(JSONB)
    model_built_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True))
    created_by: Mapped[str | None] = mapped_column(String(100))  # the API key's name
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class PlanViews(Base):
    """A plan's planned views as one ``.npz`` (``service.planning.plan_npz``)."""

    __tablename__ = "plan_views"
    __table_args__ = (
        ForeignKeyConstraint(["site_id", "plan_id"], ["plans.site_id", "plans.id"], ondelete="CASCADE"),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    plan_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class PredictionSet(Base):
    """Ranked predictions (Q × K database indices) of a model for a visit pair; files under the data dir."""

    __tablename__ = "prediction_sets"
    __table_args__ = (
        ForeignKeyConstraint(
            ["site_id", "query_visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"
        ),
        ForeignKeyConstraint(["site_id", "db_visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    query_visit_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    db_visit_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    model: Mapped[str] = mapped_column(String(100), primary_key=True)
    queries: Mapped[int] = mapped_column(Integer)
    k: Mapped[int] = mapped_column(Integer)
    database_views: Mapped[int] = mapped_column(Integer)
    path: Mapped[str] = mapped_column(Text)  # relative to the data directory
    version: Mapped[str] = mapped_column(String(64))
    report: Mapped[dict | None] = mapped_column(JSONB)  # how the uploaded names matched
    uploaded_by: Mapped[str | None] = mapped_column(String(100))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class VprModel(Base):
    """A VPR model's metadata, set at upload (a small reference table: one row per model name)."""

    __tablename__ = "vpr_models"
    __table_args__ = (
        CheckConstraint("descriptor_size IS NULL OR descriptor_size > 0", name="vpr_models_size_check"),
    )
    model: Mapped[str] = mapped_column(String(100), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    paper: Mapped[str | None] = mapped_column(Text)
    descriptor_size: Mapped[int | None] = mapped_column(Integer)
    uploaded_by: Mapped[str | None] = mapped_column(String(100))  # the key of the latest upload
    updated_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class PointCloud(Base):
    """A visit's validated dense cloud (arrays under the data directory at ``path``), migration 0011."""

    __tablename__ = "point_clouds"
    __table_args__ = (
        ForeignKeyConstraint(["site_id", "visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    crs: Mapped[str] = mapped_column(Text)
    n_points: Mapped[int] = mapped_column(BigInteger)
    n_declared: Mapped[int] = mapped_column(BigInteger)
    n_dropped: Mapped[int] = mapped_column(BigInteger)  # observed by fewer than min_observations pairs
    min_observations: Mapped[int | None] = mapped_column(Integer)
    has_colors: Mapped[bool] = mapped_column(Boolean)
    has_observations: Mapped[bool] = mapped_column(Boolean)
    format: Mapped[str] = mapped_column(String(32))
    bounds_min: Mapped[list[float]] = mapped_column(ARRAY(Float))
    bounds_max: Mapped[list[float]] = mapped_column(ARRAY(Float))
    centroid: Mapped[list[float]] = mapped_column(ARRAY(Float))
    bytes: Mapped[int] = mapped_column(BigInteger)  # size of the uploaded PLY
    path: Mapped[str] = mapped_column(Text)  # relative to the data directory
    version: Mapped[str] = mapped_column(String(64))
    uploaded_by: Mapped[str | None] = mapped_column(String(100))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class Registration(Base):
    """The similarity taking a source visit's cloud onto a target visit's, with its report."""

    __tablename__ = "registrations"
    __table_args__ = (
        ForeignKeyConstraint(
            ["site_id", "source_visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"
        ),
        ForeignKeyConstraint(
            ["site_id", "target_visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"
        ),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    source_visit_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_visit_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int | None] = mapped_column(BigInteger)
    config: Mapped[str | None] = mapped_column(String(32))
    stages: Mapped[list] = mapped_column(JSONB)
    crs: Mapped[str] = mapped_column(Text)
    similarity: Mapped[dict] = mapped_column(JSONB)  # Similarity.to_dict()
    p99_m: Mapped[float] = mapped_column(Float)  # the paper's p99 of final correspondence distances: t_e
    p99_mutual_m: Mapped[float] = mapped_column(Float)
    result: Mapped[dict] = mapped_column(JSONB)  # RegistrationResult.to_dict()
    source_cloud_version: Mapped[str] = mapped_column(String(64))
    target_cloud_version: Mapped[str] = mapped_column(String(64))
    created_by: Mapped[str | None] = mapped_column(String(100))
    computed_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class PoseAdjustment(Base):
    """A visit whose poses were moved: its rig extrinsics before, and what was done (``steps``)."""

    __tablename__ = "pose_adjustments"
    __table_args__ = (
        ForeignKeyConstraint(["site_id", "visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    visit_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    original_r_vc: Mapped[list[float]] = mapped_column(ARRAY(Float))
    original_t_vc: Mapped[list[float]] = mapped_column(ARRAY(Float))
    steps: Mapped[list] = mapped_column(JSONB)
    applied_version: Mapped[int] = mapped_column(
        BigInteger
    )  # the visit's content_version after the last step
    updated_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class OriginalViewPose(Base):
    """A view's pose columns before its visit's first adjustment (copied from ``views`` as stored)."""

    __tablename__ = "original_view_poses"
    __table_args__ = (
        ForeignKeyConstraint(["site_id", "view_id"], ["views.site_id", "views.id"], ondelete="CASCADE"),
        Index("original_view_poses_visit_idx", "site_id", "visit_id"),
    )
    site_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    view_id: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    visit_id: Mapped[int] = mapped_column(Integer)
    lat: Mapped[float] = mapped_column(Float)
    lon: Mapped[float] = mapped_column(Float)
    depth: Mapped[float] = mapped_column(Float)
    roll: Mapped[float] = mapped_column(Float)
    pitch: Mapped[float] = mapped_column(Float)
    heading: Mapped[float] = mapped_column(Float)
    altitude: Mapped[float | None] = mapped_column(Float)
    corner_ranges: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    rotation_local_camera: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    footprint_given: Mapped[list[float] | None] = mapped_column(ARRAY(Float))
    north: Mapped[float] = mapped_column(Float)
    east: Mapped[float] = mapped_column(Float)
    source: Mapped[dict | None] = mapped_column(JSON)  # the view's source fields as they were


class ApiKey(Base):
    """An API key: only its SHA-256 digest and a non-secret prefix are stored (never the key).

    ``site_ids`` NULL: every site. Revoked keys stay, so recorded key names keep their meaning.
    """

    __tablename__ = "api_keys"
    __table_args__ = (CheckConstraint("scope IN ('read', 'write', 'admin')", name="api_keys_scope_check"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    scope: Mapped[str] = mapped_column(String(16))
    site_ids: Mapped[list[int] | None] = mapped_column(ARRAY(Integer))
    prefix: Mapped[str] = mapped_column(String(16), index=True)
    key_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    last_used_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    revoked_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
