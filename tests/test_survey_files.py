"""Survey files without loss (issue 17): detection, source fields, export back, errors that say what to do.

Round trips compare the written text with the original, and also read both files here, field by
field, independently of the service's parsers (plain ``split``/``csv``), within each cell's printed
precision. Computed fields are checked against pyproj (transverse Mercator X/Y, geodesic edge
lengths) and against rotations built here from their definitions (SNAME attitude, the stereo
rig reading p_ned = Rz(ez) Ry(ey) Rx(ex) p_stereo of :mod:`service.ingest.acfr_stereo_pose`).
"""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
from acfr_fixture import FIXTURE_ORIGIN, data_line_numbers, lawnmower_track, make_stereo_pose_file
from pyproj import Geod, Transformer

from service.domain.views import ViewInputError, ViewTable
from service.geometry.camera_model import Camera, Extrinsics, xyz_euler_from_rotation
from service.geometry.footprints import compute_footprints
from service.geometry.geodesy import LocalFrame
from service.ingest.detect import detect_format
from service.ingest.export import ExportError, export_views
from service.ingest.export_acfr import acfr_fields
from service.ingest.file_meta import file_meta_from_json
from service.ingest.formats import ParsedViews, parse_views_file, resolve_format
from service.ingest.generic_csv import VIEWS_CSV_EXAMPLE
from service.ingest.source_fields import attach_source, source_records

LAT0, LON0 = FIXTURE_ORIGIN
CAMERA = Camera(width=1360, height=1024, fx=1868.0, fy=1868.0, cx=680.0, cy=512.0)


def tmerc(lat0: float, lon0: float) -> Transformer:
    return Transformer.from_crs(
        "EPSG:4326",
        f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs",
        always_xy=True,
    )


def decimals(cell: str) -> int:
    return len(cell.partition(".")[2])


def assert_same_fields(original: list[list[str]], written: list[list[str]]) -> None:
    """Equal cell by cell: text cells exactly, numbers within half a unit of the original's last digit."""
    assert len(written) == len(original)
    for a_row, b_row in zip(original, written, strict=True):
        assert len(a_row) == len(b_row)
        for a, b in zip(a_row, b_row, strict=True):
            try:
                x = float(a)
            except ValueError:
                assert a == b
                continue
            if not a:
                assert b == ""
                continue
            assert abs(float(b) - x) <= 0.5 * 10 ** -decimals(a) * (1 + 1e-9), (a, b)


def acfr_rows(text: str) -> list[list[str]]:
    return [text.split("\n")[k - 1].split() for k in data_line_numbers(text)]


def reparse(fmt: str, text: str) -> ParsedViews:
    return parse_views_file(fmt, text.encode())


def through_json(parsed: ParsedViews) -> tuple[ViewTable, object]:
    """What the database keeps (per-view JSON source, per-visit JSON metadata), read back."""
    records = json.loads(json.dumps(source_records(parsed.views)))
    meta = file_meta_from_json(json.loads(json.dumps(parsed.meta.to_json())))
    v = parsed.views
    bare = ViewTable(
        image=list(v.image),
        lat=v.lat.copy(),
        lon=v.lon.copy(),
        depth=v.depth.copy(),
        roll=v.roll.copy(),
        pitch=v.pitch.copy(),
        heading=v.heading.copy(),
        altitude=v.altitude.copy(),
        timestamp=None if v.timestamp is None else v.timestamp.copy(),
        rotation_local_camera=v.rotation_local_camera,
        footprint_lonlat=v.footprint_lonlat,
    )
    return attach_source(bare, records, parsed.format), meta


# --- realistic files ------------------------------------------------------------------------------


def sirius_style_file(n_rows: int, seed: int = 7, newline: str = "\n") -> str:
    """A stereo pose file printed as seabed_slam's C code would with mixed precision, tabs only,
    comment lines between rows and after the last one."""
    base = make_stereo_pose_file(n_rows, seed=seed, mount_tilt_ex=0.03)
    header = [ln for ln in base.split("\n") if ln.startswith("%")]
    header[2] = "% Produced by seabed_slam (renav 2009-06-20)"
    formats = ("{:d}", "{:.6f}", "{:.12f}", "{:.12f}", *["{:.4f}"] * 3, *["{:.6f}"] * 3, "{}", "{}", "{:.3f}")
    formats += ("{:.3f}", "{:d}")
    lines = [*header, f"ORIGIN_LATITUDE {LAT0:.12f}", f"ORIGIN_LONGITUDE {LON0:.12f}"]
    for k, row in enumerate(acfr_rows(base)):
        values = [
            int(row[0]),
            *map(float, row[1:10]),
            row[10],
            row[11],
            float(row[12]),
            float(row[13]),
            int(row[14]),
        ]
        if k == n_rows // 2:
            lines.append("% --- loop closure segment ---")
            lines.append("")
        lines.append("\t".join(f.format(v) for f, v in zip(formats, values, strict=True)))
    lines.append("% end of file")
    return newline.join(lines) + newline


IMOS_COLUMNS = [
    *("campaign_code", "dive_code", "image_filename", "longitude", "latitude", "image_width"),
    *("depth_sensor", "altitude_sensor", "depth", "sea_water_temperature", "sea_water_salinity"),
    *("chlorophyll_concentration_in_sea_water", "backscattering_ratio", "colored_dissolved_organic_matter"),
    *("time", "cluster_tag", "up_left_lon", "up_left_lat", "up_right_lon", "up_right_lat"),
    *("low_right_lon", "low_right_lat", "low_left_lon", "low_left_lat", "notes"),
]


def imos_file(n_rows: int, seed: int = 3, delimiter: str = ",") -> str:
    """An IMOS AUV-viewer CSV of a lawnmower dive: footprints turn with the heading, some water
    properties are empty, one unknown column holds text with commas."""
    rng = np.random.default_rng(seed)
    north, east, heading = lawnmower_track(n_rows)
    frame = LocalFrame(LAT0, LON0)
    lat, lon = frame.to_wgs84(north, east)
    altitude = 2.0 + rng.normal(0, 0.05, n_rows)
    depth_sensor = 28.0 + rng.normal(0, 0.1, n_rows)
    half_w, half_h = 0.8 * altitude, 0.6 * altitude
    out = io.StringIO()
    writer = csv.writer(out, delimiter=delimiter, lineterminator="\n")
    writer.writerow(IMOS_COLUMNS)
    for i in range(n_rows):
        fwd = np.array([math.cos(heading[i]), math.sin(heading[i])])  # image top = forward
        right = np.array([-fwd[1], fwd[0]])
        centre = np.array([north[i], east[i]])
        corners = [
            centre + s * half_h[i] * fwd + t * half_w[i] * right
            for s, t in ((1, -1), (1, 1), (-1, 1), (-1, -1))
        ]
        clat, clon = frame.to_wgs84(np.array([c[0] for c in corners]), np.array([c[1] for c in corners]))
        stamp = 1396068148 + i
        when = f"{np.datetime64(stamp, 's').astype(object):%Y%m%dT%H%M%S}Z"
        salinity = "" if i % 3 else f"{35.2 + rng.normal(0, 0.01):.3f}"
        writer.writerow(
            [
                "r20140329_rottnest",
                "r20140329_044228_rott_05",
                f"PR_{20140329}_{i:06d}_LC16",
                f"{lon[i]:.8f}",
                f"{lat[i]:.8f}",
                f"{2 * half_w[i]:.3f}",
                f"{depth_sensor[i]:.2f}",
                f"{altitude[i]:.3f}",
                f"{depth_sensor[i] + altitude[i]:.2f}",
                f"{19.6 + rng.normal(0, 0.05):.4f}",
                salinity,
                "",
                "",
                "",
                when,
                f"{i // 40}",
                *(f"{v:.8f}" for k in range(4) for v in (clon[k], clat[k])),
                "sand, seagrass" if i % 7 == 0 else "",
            ]
        )
    return out.getvalue()


# --- round trips --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: make_stereo_pose_file(300, seed=1),
        lambda: make_stereo_pose_file(300, seed=2, mount_tilt_ex=0.05, latlon_error_m={5: 2.0}),
        lambda: sirius_style_file(400),
        lambda: sirius_style_file(50, newline="\r\n"),
    ],
    ids=["fixture", "fixture-tilted", "sirius-precision", "sirius-crlf"],
)
def test_acfr_ingest_export_is_identical(make) -> None:  # type: ignore[no-untyped-def]
    original = make()
    parsed = reparse("acfr", original)
    written = export_views("acfr-stereo-pose", parsed.views, parsed.meta)
    assert_same_fields(acfr_rows(original), acfr_rows(written))
    assert written == original
    # Through the database's representation (JSON source per view, JSON metadata per visit).
    views, meta = through_json(parsed)
    assert export_views("acfr", views, meta) == original


def test_acfr_shortest_repr_columns_round_trip_exactly() -> None:
    """Cells printed with varying decimals (Python repr): written with the shortest round-trip text."""
    text = make_stereo_pose_file(30, seed=4)
    rows = acfr_rows(text)
    lines = [ln for ln in text.split("\n") if ln.startswith(("%", "ORIGIN_"))]
    for row in rows:
        lines.append(
            "\t".join([row[0], *(repr(float(c)) for c in row[1:10]), row[10], row[11], "2.5", "1.5", row[14]])
        )
    lines[-1] = lines[-1].replace("\t2.5\t", "\t2.25\t")
    original = "\n".join(lines) + "\n"
    parsed = reparse("acfr", original)
    assert parsed.meta.decimals["altitude"] is None and parsed.meta.decimals["image_radius"] == 1
    written = export_views("acfr", parsed.views, parsed.meta)
    assert written == original
    assert_same_fields(acfr_rows(original), acfr_rows(written))


def test_imos_ingest_export_is_identical() -> None:
    for delimiter in (",", ";"):
        original = imos_file(250, delimiter=delimiter)
        parsed = reparse("imos", original)
        written = export_views("imos-csv", parsed.views, parsed.meta)
        assert_same_fields(
            list(csv.reader(io.StringIO(original), delimiter=delimiter)),
            list(csv.reader(io.StringIO(written), delimiter=delimiter)),
        )
        assert written == original
        views, meta = through_json(parsed)
        assert export_views("imos", views, meta) == original


def test_imos_reordered_columns_and_extended_time_round_trip() -> None:
    original = imos_file(40)
    rows = list(csv.reader(io.StringIO(original)))
    order = list(reversed(range(len(rows[0]))))
    t = rows[0].index("time")
    for row in rows[1:]:
        s = row[t]
        row[t] = f"{s[:4]}-{s[4:6]}-{s[6:8]}T{s[9:11]}:{s[11:13]}:{s[13:15]}.250+00:00"
    out = io.StringIO()
    csv.writer(out, lineterminator="\r\n").writerows([[r[k] for k in order] for r in rows])
    text = out.getvalue()
    parsed = reparse("auto", text)
    assert parsed.format == "imos-csv" and parsed.detected
    assert parsed.views.timestamp[0] % 1 == 0.25
    assert export_views("imos", parsed.views, parsed.meta) == text


# --- source fields ------------------------------------------------------------------------------


def test_every_acfr_field_is_kept_typed() -> None:
    text = make_stereo_pose_file(20, seed=5)
    rows = acfr_rows(text)
    v = reparse("acfr", text).views
    assert v.source_format == "acfr-stereo-pose"
    s = v.source
    assert s["pose_id"].dtype == np.int64 and s["pose_id"].tolist() == [int(r[0]) for r in rows]
    assert s["crossover"].dtype == np.int64 and s["crossover"].tolist() == [int(r[14]) for r in rows]
    assert s["right_image"].tolist() == [r[11] for r in rows]
    for name, k in (
        ("x_north", 4),
        ("y_east", 5),
        ("euler_x", 7),
        ("euler_y", 8),
        ("euler_z", 9),
        ("image_radius", 13),
    ):
        assert s[name].dtype == np.float64
        np.testing.assert_array_equal(s[name], [float(r[k]) for r in rows])
    # the others are the view's own columns
    np.testing.assert_array_equal(v.timestamp, [float(r[1]) for r in rows])
    np.testing.assert_array_equal(v.depth, [float(r[6]) for r in rows])
    assert v.image == [r[10] for r in rows]
    records = source_records(v)
    assert records[3] == {
        "pose_id": 4,
        "x_north": float(rows[3][4]),
        "y_east": float(rows[3][5]),
        "euler_x": float(rows[3][7]),
        "euler_y": float(rows[3][8]),
        "euler_z": float(rows[3][9]),
        "right_image": rows[3][11],
        "image_radius": float(rows[3][13]),
        "crossover": int(rows[3][14]),
    }
    sub = v.take(np.array([4, 2]))
    assert sub.source["pose_id"].tolist() == [5, 3] and sub.source_format == "acfr-stereo-pose"


def test_every_imos_field_is_kept_typed() -> None:
    text = imos_file(30)
    rows = list(csv.DictReader(io.StringIO(text)))
    v = reparse("imos", text).views
    s = v.source
    assert set(s) == {
        "campaign_code",
        "dive_code",
        "image_width",
        "depth",
        "sea_water_temperature",
        "sea_water_salinity",
        "chlorophyll_concentration_in_sea_water",
        "backscattering_ratio",
        "colored_dissolved_organic_matter",
        "cluster_tag",
        "notes",
    }
    assert s["dive_code"].tolist() == [r["dive_code"] for r in rows]
    assert s["cluster_tag"].dtype == np.int64 and s["cluster_tag"].tolist() == [
        int(r["cluster_tag"]) for r in rows
    ]
    np.testing.assert_array_equal(s["image_width"], [float(r["image_width"]) for r in rows])
    assert np.isnan(s["sea_water_salinity"][1]) and s["sea_water_salinity"][0] == float(
        rows[0]["sea_water_salinity"]
    )
    assert s["notes"].tolist()[:2] == ["sand, seagrass", ""]
    record = source_records(v)[1]
    assert record["sea_water_salinity"] is None and record["cluster_tag"] == 0 and record["notes"] == ""


def test_imos_numeric_column_with_text_is_kept_as_text() -> None:
    text = imos_file(5).replace(",19.", ",n/a19.", 1)
    v = reparse("imos", text).views
    assert v.source["sea_water_temperature"].dtype == object
    assert v.source["sea_water_temperature"][0].startswith("n/a19.")


def test_unknown_csv_columns_are_kept_as_text() -> None:
    text = VIEWS_CSV_EXAMPLE.replace("range_bl\n", "range_bl,substrate,score\n", 1)
    text = text.replace(",,,,\n", ",,,,,sand,0.50\n").replace(",2.27\n", ",2.27,reef,1\n")
    parsed = reparse("csv", text)
    assert parsed.views.source["substrate"].tolist() == ["sand", "sand", "reef"]
    assert parsed.views.source["score"].tolist() == ["0.50", "0.50", "1"]
    assert any("substrate, score" in w for w in parsed.warnings)
    assert parsed.meta.columns[-2:] == ["substrate", "score"]


# --- export of views from other sources ---------------------------------------------------------


def rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """Right-handed rotations about a fixed axis, built from their definition (N, 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros((len(angle), 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[:, axis, axis] = 1.0
    m[:, i, i], m[:, j, j] = c, c
    m[:, i, j], m[:, j, i] = -s, s
    return m


def vehicle_views(n: int = 40, seed: int = 0) -> ViewTable:
    rng = np.random.default_rng(seed)
    north, east, heading = lawnmower_track(n)
    lat, lon = LocalFrame(LAT0, LON0).to_wgs84(north + 3.0, east - 2.0)
    return ViewTable(
        image=[f"img_{i:04d}.jpg" for i in range(n)],
        lat=lat,
        lon=lon,
        depth=25.0 + rng.normal(0, 0.1, n),
        roll=rng.normal(0, 2.0, n),
        pitch=rng.normal(0, 2.0, n),
        heading=np.degrees(heading) % 360 + rng.normal(0, 1.0, n),
        altitude=2.0 + rng.normal(0, 0.05, n),
        timestamp=1244852344.0 + 0.5 * np.arange(n),
    )


def test_acfr_euler_angles_of_a_vehicle_attitude_hand_checked() -> None:
    views = ViewTable(
        image=["a", "b", "c"],
        lat=np.full(3, LAT0),
        lon=np.full(3, LON0),
        depth=np.full(3, 20.0),
        roll=np.zeros(3),
        pitch=np.array([0.0, 0.0, 10.0]),
        heading=np.array([0.0, 90.0, 0.0]),
        altitude=np.full(3, 2.0),
        timestamp=np.array([1.0, 2.0, 3.0]),
    )
    f = acfr_fields(
        views,
        origin=FIXTURE_ORIGIN,
        footprint_lonlat=compute_footprints(
            views, CAMERA, Extrinsics(), LocalFrame(LAT0, LON0)
        ).corners_lonlat,
    )
    # Default mount (image top forward): heading 0 → image right = east, so ez = +90° (module docs);
    # heading 90° → ez = 180°. Nose up 10° on heading 0: R_lc = Ry(10°)·Rz(90°) = Rz(90°)·Rx(10°)
    # (a rotation about north, seen after the 90° yaw, is one about the rig's x), so ex = pitch.
    np.testing.assert_allclose(f["euler_z"], [math.pi / 2, math.pi, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(f["euler_x"], [0.0, 0.0, math.radians(10.0)], atol=1e-12)
    np.testing.assert_allclose(f["euler_y"], 0.0, atol=1e-12)
    np.testing.assert_allclose(f["x_north"], 0.0, atol=1e-9)
    np.testing.assert_allclose(f["y_east"], 0.0, atol=1e-9)
    assert f["pose_id"].tolist() == [1, 2, 3] and f["right_image"].tolist() == ["-", "-", "-"]


def test_xyz_euler_from_rotation_inverts_independent_rotations() -> None:
    rng = np.random.default_rng(11)
    ex, ez = rng.uniform(-math.pi, math.pi, (2, 500))
    ey = rng.uniform(-1.5, 1.5, 500)
    r = rot(2, ez) @ rot(1, ey) @ rot(0, ex)
    got = xyz_euler_from_rotation(r)
    for a, b in zip(got, (ex, ey, ez), strict=True):
        np.testing.assert_allclose(np.angle(np.exp(1j * (a - b))), 0.0, atol=1e-12)


def test_acfr_export_of_vehicle_views_reproduces_their_footprints() -> None:
    """Attitude + a tilted, offset camera mount → rig angles and camera positions; read back, the
    stereo pose file gives the same footprints, and X/Y are pyproj's transverse Mercator."""
    views = vehicle_views()
    tilt = math.radians(12.0)
    mount = Extrinsics(
        rotation=np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ rot(0, np.array([tilt]))[0],
        translation=np.array([0.6, -0.15, 0.3]),
    )
    frame = LocalFrame(LAT0, LON0)
    want = compute_footprints(views, CAMERA, mount, frame)
    text = export_views(
        "acfr", views, None, origin=FIXTURE_ORIGIN, extrinsics=mount, footprint_lonlat=want.corners_lonlat
    )
    parsed = reparse("auto", text)
    assert parsed.format == "acfr-stereo-pose" and parsed.origin == FIXTURE_ORIGIN
    assert not [w for w in parsed.warnings if "disagree" in w]
    got = compute_footprints(parsed.views, CAMERA, Extrinsics(), frame)
    np.testing.assert_allclose(got.corners_local, want.corners_local, atol=1e-6)

    rows = acfr_rows(text)
    num = np.array([[float(r[k]) for k in (2, 3, 4, 5)] for r in rows])
    east, north = tmerc(LAT0, LON0).transform(num[:, 1], num[:, 0])
    np.testing.assert_allclose(num[:, 2], north, atol=1e-6)
    np.testing.assert_allclose(num[:, 3], east, atol=1e-6)
    # The rows' positions are the camera's: the vehicle's moved by the lever arm R_lv · t_vc.
    r_lv = (
        rot(2, np.radians(views.heading)) @ rot(1, np.radians(views.pitch)) @ rot(0, np.radians(views.roll))
    )
    arm = r_lv @ mount.translation
    n_row, e_row = frame.to_local(num[:, 0], num[:, 1])
    n_veh, e_veh = frame.to_local(views.lat, views.lon)
    np.testing.assert_allclose(n_row - n_veh, arm[:, 0], atol=1e-6)
    np.testing.assert_allclose(e_row - e_veh, arm[:, 1], atol=1e-6)
    np.testing.assert_allclose([float(r[6]) for r in rows], views.depth + arm[:, 2], atol=1e-9)
    np.testing.assert_allclose(
        [float(r[6]) + float(r[12]) for r in rows], views.depth + views.altitude, atol=1e-9
    )  # same seafloor
    radius = [float(r[13]) for r in rows]
    corners_ne = want.corners_local[..., :2]
    np.testing.assert_allclose(
        radius,
        np.linalg.norm(corners_ne - corners_ne.mean(axis=1, keepdims=True), axis=-1).max(axis=1),
        rtol=1e-6,
    )


def test_imos_export_of_computed_footprints() -> None:
    views = vehicle_views(25, seed=2)
    frame = LocalFrame(LAT0, LON0)
    batch = compute_footprints(views, CAMERA, Extrinsics(), frame)
    text = export_views(
        "imos",
        views,
        None,
        footprint_lonlat=batch.corners_lonlat,
        defaults={"campaign_code": "rottnest", "dive_code": "visit-2009"},
    )
    rows = list(csv.DictReader(io.StringIO(text)))
    assert list(rows[0])[:3] == ["campaign_code", "dive_code", "image_filename"]
    assert {r["dive_code"] for r in rows} == {"visit-2009"}
    assert rows[0]["time"] == "20090613T001904.000Z" and rows[1]["time"] == "20090613T001904.500Z"
    parsed = reparse("auto", text)
    assert parsed.format == "imos-csv"
    np.testing.assert_array_equal(parsed.views.footprint_lonlat, batch.corners_lonlat)
    np.testing.assert_array_equal(parsed.views.depth, views.depth)
    np.testing.assert_allclose(parsed.views.source["depth"], views.depth + views.altitude, rtol=1e-15)
    np.testing.assert_array_equal(parsed.views.timestamp, views.timestamp)
    # image_width: mean geodesic length of the top and bottom edges (pyproj.Geod, not the service)
    geod = Geod(ellps="WGS84")
    c = batch.corners_lonlat
    top = geod.inv(c[:, 0, 0], c[:, 0, 1], c[:, 1, 0], c[:, 1, 1])[2]
    bottom = geod.inv(c[:, 3, 0], c[:, 3, 1], c[:, 2, 0], c[:, 2, 1])[2]
    np.testing.assert_allclose(parsed.views.source["image_width"], (top + bottom) / 2, rtol=1e-6)


def test_cross_format_exports() -> None:
    """ACFR → IMOS (corners from computed footprints) and IMOS → ACFR (radius from given corners)."""
    acfr = reparse("acfr", make_stereo_pose_file(30, seed=8))
    batch = compute_footprints(acfr.views, CAMERA, Extrinsics(), LocalFrame(LAT0, LON0))
    as_imos = reparse(
        "imos", export_views("imos", acfr.views, acfr.meta, footprint_lonlat=batch.corners_lonlat)
    )
    np.testing.assert_array_equal(as_imos.views.footprint_lonlat, batch.corners_lonlat)
    assert as_imos.views.image == acfr.views.image

    imos = reparse("imos", imos_file(20))
    as_acfr = reparse("acfr", export_views("acfr", imos.views, imos.meta, origin=FIXTURE_ORIGIN))
    np.testing.assert_array_equal(as_acfr.views.lat, imos.views.lat)
    np.testing.assert_array_equal(as_acfr.views.altitude, imos.views.altitude)
    # imos_file's footprints are 1.6 a × 1.2 a for altitude a: half the diagonal is a (to the
    # 1e-8° corners and the 3-decimal altitude).
    np.testing.assert_allclose(as_acfr.views.source["image_radius"], imos.views.altitude, atol=3e-3)


def test_export_computes_footprints_from_the_camera() -> None:
    views = vehicle_views(12, seed=4)
    mount = Extrinsics(translation=np.array([0.2, 0.0, 0.1]))
    batch = compute_footprints(views, CAMERA, mount, LocalFrame(LAT0, LON0))
    with_camera = export_views("imos", views, None, extrinsics=mount, camera=CAMERA, origin=FIXTURE_ORIGIN)
    given = export_views("imos", views, None, footprint_lonlat=batch.corners_lonlat)
    assert with_camera == given


def test_export_errors_name_view_and_field() -> None:
    views = vehicle_views(5)
    with pytest.raises(ExportError) as err:
        export_views("acfr", views, None)  # no footprints for the bounding radius
    assert err.value.field == "image_radius" and err.value.image == "img_0000.jpg"
    views.timestamp[2] = np.nan
    with pytest.raises(ExportError) as err:
        export_views("acfr", views, None)
    assert (err.value.field, err.value.image) == ("timestamp", "img_0002.jpg")
    with pytest.raises(ExportError) as err:
        export_views("imos", views, None)
    assert err.value.field == "up_left_lon" and "footprints" in str(err.value)
    with pytest.raises(ValueError, match="acfr-stereo-pose, imos-csv"):
        export_views("csv", views, None)


# --- detection and aliases ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "want"),
    [
        (lambda: make_stereo_pose_file(10, seed=0), "acfr-stereo-pose"),
        (lambda: sirius_style_file(10, newline="\r\n"), "acfr-stereo-pose"),
        (
            lambda: "\n".join(ln for ln in make_stereo_pose_file(10).split("\n") if not ln.startswith("%")),
            "acfr-stereo-pose",
        ),
        (lambda: "\ufeff" + make_stereo_pose_file(10, seed=0), "acfr-stereo-pose"),
        (lambda: imos_file(10), "imos-csv"),
        (lambda: imos_file(10, delimiter=";"), "imos-csv"),
        (lambda: "\n\n" + imos_file(10).replace("campaign_code", "Campaign_Code"), "imos-csv"),
        (lambda: VIEWS_CSV_EXAMPLE, "csv"),
        (
            lambda: VIEWS_CSV_EXAMPLE.replace("image,", "filename,").replace(",lat,lon,", ",latitude,lng,"),
            "csv",
        ),
        (lambda: VIEWS_CSV_EXAMPLE.replace(",", "\t"), "csv"),
    ],
    ids=[
        "acfr",
        "acfr-crlf",
        "acfr-no-comments",
        "acfr-bom",
        "imos",
        "imos-semicolon",
        "imos-case",
        "csv",
        "csv-aliases",
        "csv-tabs",
    ],
)
def test_every_format_is_detected(make, want: str) -> None:  # type: ignore[no-untyped-def]
    text = make()
    assert detect_format(text.encode("utf-8")) == want
    parsed = parse_views_file("auto", text.encode("utf-8"))
    assert parsed.format == want and parsed.detected and len(parsed.views) >= 3


def test_format_names_and_aliases() -> None:
    assert [
        resolve_format(x) for x in ("acfr", "ACFR", "acfr-stereo-pose", "imos", "imos_csv", "csv", " Auto ")
    ] == [
        "acfr-stereo-pose",
        "acfr-stereo-pose",
        "acfr-stereo-pose",
        "imos-csv",
        "imos-csv",
        "csv",
        "auto",
    ]
    with pytest.raises(ValueError, match="acfr-stereo-pose, imos-csv, csv"):
        resolve_format("geojson")
    assert parse_views_file("acfr", make_stereo_pose_file(5).encode()).format == "acfr-stereo-pose"
    assert parse_views_file("imos", imos_file(5)).format == "imos-csv"


# --- errors that say what to do -----------------------------------------------------------------

ACFR = make_stereo_pose_file(30, seed=1)
IMOS = imos_file(10)


def _duplicate_acfr() -> str:
    lines = ACFR.split("\n")
    numbers = data_line_numbers(ACFR)
    first = lines[numbers[3] - 1].split(" \t")[10]
    cells = lines[numbers[20] - 1].split(" \t")
    cells[10] = first
    lines[numbers[20] - 1] = " \t".join(cells)
    return "\n".join(lines)


def _duplicate_csv() -> str:
    return VIEWS_CSV_EXAMPLE.replace("PR_20090613_001906_000_LC16.png", "PR_20090613_001904_000_LC16.png")


def _imos_without(column: str) -> str:
    rows = list(csv.reader(io.StringIO(IMOS)))
    k = rows[0].index(column)
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows([r[:k] + r[k + 1 :] for r in rows])
    return out.getvalue()


ACFR_ROWS = data_line_numbers(ACFR)
WRONG_UPLOADS = [
    # (id, format asked, content, (field, line), words the message must hold)
    (
        "acfr-as-imos",
        "imos-csv",
        ACFR,
        ("format", 1),
        [
            "looks like an ACFR stereo pose file",
            "not an IMOS AUV-viewer CSV",
            "line 1",
            "STEREO_POSE_FILE",
            "?format=acfr-stereo-pose",
        ],
    ),
    (
        "acfr-as-csv",
        "csv",
        ACFR,
        ("format", 1),
        ["looks like an ACFR stereo pose file", "?format=acfr-stereo-pose"],
    ),
    (
        "imos-as-acfr",
        "acfr",
        IMOS,
        ("format", 1),
        [
            "looks like an IMOS AUV-viewer CSV",
            "not an ACFR stereo pose file",
            "header (line 1)",
            "?format=imos-csv",
        ],
    ),
    ("imos-as-csv", "csv", IMOS, ("format", 1), ["looks like an IMOS AUV-viewer CSV", "?format=imos-csv"]),
    (
        "csv-as-acfr",
        "acfr-stereo-pose",
        VIEWS_CSV_EXAMPLE,
        ("format", 1),
        ["looks like the service's views CSV", "?format=csv"],
    ),
    (
        "csv-as-imos",
        "imos",
        VIEWS_CSV_EXAMPLE,
        ("format", 1),
        ["looks like the service's views CSV", "?format=csv"],
    ),
    ("empty-auto", "auto", "", (None, None), ["empty file"]),
    ("bom-only-acfr", "acfr", "\ufeff", (None, None), ["empty file"]),
    ("whitespace-imos", "imos", " \r\n\t\n", (None, None), ["empty file"]),
    ("whitespace-csv", "csv", "\n\n", (None, None), ["empty file"]),
    (
        "unrecognised",
        "auto",
        "hello,world\n1,2\n",
        ("format", 1),
        [
            "unrecognised file format",
            "acfr-stereo-pose: no '% STEREO_POSE_FILE'",
            "imos-csv: the header (line 1) lacks image_filename",
            "csv: the header (line 1) lacks image, lat, lon",
            "?format=",
        ],
    ),
    (
        "json",
        "auto",
        '{"views": [{"image": "a.png"}]}',
        ("format", 1),
        ["looks like JSON", "application/json"],
    ),
    (
        "ambiguous",
        "auto",
        "image_filename,dive_code,roll,pitch\na,b,0,0\n",
        ("format", None),
        [
            "ambiguous",
            "imos-csv (the header (line 1) has IMOS columns",
            "csv (the header (line 1) has views CSV columns",
        ],
    ),
    (
        "imos-missing-corner",
        "auto",
        _imos_without("up_right_lat"),
        ("up_right_lat", 1),
        ["imos-csv file", "missing required column(s) up_right_lat"],
    ),
    (
        "acfr-missing-origin",
        "auto",
        ACFR.replace("ORIGIN_LONGITUDE", "% ORIGIN_LONGITUDE"),
        ("ORIGIN_LONGITUDE", ACFR_ROWS[0]),
        ["acfr-stereo-pose file", "ORIGIN_LONGITUDE"],
    ),
    (
        "acfr-bad-cell",
        "auto",
        ACFR.replace(ACFR.split("\n")[ACFR_ROWS[4] - 1].split(" \t")[6], "12,5", 1),
        ("z_depth", ACFR_ROWS[4]),
        ["acfr-stereo-pose file", f"line {ACFR_ROWS[4]}", "'12,5' is not a number"],
    ),
    (
        "acfr-duplicate",
        "acfr",
        _duplicate_acfr(),
        ("image", ACFR_ROWS[20]),
        [f"appears on lines {ACFR_ROWS[3]} and {ACFR_ROWS[20]}"],
    ),
    ("csv-duplicate", "auto", _duplicate_csv(), ("image", 4), ["appears on lines 2 and 4"]),
    # found by the fuzzer: a lone CR in the header line, and a first field over the csv module's limit
    ("lone-cr-csv", "csv", "\U000947bbE\rK", ("image", 1), ["csv file", "missing required column(s)"]),
    (
        "lone-cr-auto",
        "auto",
        "\U000947bbE\rK",
        ("format", 1),
        ["unrecognised file format", "csv: the header"],
    ),
    ("long-field-csv", "csv", '"' + "a" * 200_000, (None, 1), ["line 1", "longer than 131072 characters"]),
    ("long-field-auto", "auto", "a" * 200_000 + ",b\n", ("format", 1), ["unrecognised file format"]),
]


@pytest.mark.parametrize(
    ("fmt", "content", "where", "words"), [w[1:] for w in WRONG_UPLOADS], ids=[w[0] for w in WRONG_UPLOADS]
)
def test_wrong_uploads_get_errors_that_say_what_to_do(
    fmt: str, content: str, where: tuple, words: list[str]
) -> None:
    with pytest.raises(ViewInputError) as err:
        parse_views_file(fmt, content.encode("utf-8"))
    message = str(err.value)
    print(f"\n{fmt}: {message}")
    for word in words:
        assert word in message, message
    assert (err.value.field, err.value.line) == where, message
    assert "index" not in message and "row has" not in message
    if words == ["empty file"]:
        assert message == "empty file"


def test_duplicates_without_lines_say_indices() -> None:
    views = vehicle_views(4)
    views.image[3] = views.image[1]
    with pytest.raises(ViewInputError) as err:
        views.validate()
    assert "'img_0001.jpg' appears at indices 1 and 3" in str(err.value) and err.value.index == 3


def test_imos_duplicate_reported_by_lines() -> None:
    text = IMOS.replace("PR_20140329_000004_LC16", "PR_20140329_000001_LC16")
    with pytest.raises(ViewInputError) as err:
        parse_views_file("imos", text)
    assert "'PR_20140329_000001_LC16' appears on lines 3 and 6" in str(err.value)
    assert err.value.detail()["line"] == 6 and "index" not in err.value.detail()


def test_explicit_format_that_parses_but_looks_like_another_warns() -> None:
    """An IMOS file with roll/pitch/heading/altitude columns parses as the views CSV (its depth is
    then the seafloor's); the upload says it looks like IMOS."""
    rows = list(csv.reader(io.StringIO(imos_file(5))))
    rows[0] += ["roll", "pitch", "heading", "altitude"]
    for row in rows[1:]:
        row += ["0", "0", "90", "2.0"]
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    parsed = parse_views_file("csv", out.getvalue())
    [warning] = [w for w in parsed.warnings if "looks like" in w]
    assert "an IMOS AUV-viewer CSV" in warning and "?format=imos-csv" in warning
    assert not [w for w in reparse("imos", imos_file(5)).warnings if "looks like" in w]


def test_epoch_time_column_with_varying_decimals_round_trips() -> None:
    rows = list(csv.reader(io.StringIO(imos_file(6))))
    t = rows[0].index("time")
    for k, row in enumerate(rows[1:]):
        row[t] = repr(1396068148 + k * 0.25)
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    parsed = reparse("imos", out.getvalue())
    assert parsed.meta.time_layout.fraction_digits == -1
    assert export_views("imos", parsed.views, parsed.meta) == out.getvalue()
