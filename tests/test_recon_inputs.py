"""Reading what a flight leaves: images of every format, EXIF and DJI XMP, SRT, flight log, GCPs, video."""

from __future__ import annotations

import cv2
import numpy as np
import piexif
import pytest
from PIL import Image

from core.errors import UserError
from geometry.geodesy import enu_to_wgs84, wgs84_to_enu
from reconstruction.georegister import triangulate
from reconstruction.inputs import collect_images, decode, parse_dji_xmp, to_gray8
from reconstruction.sidecars import interpolate_fixes, parse_srt, read_flight_log, read_gcp_list
from reconstruction.video import sample_video, video_fps
from tests.test_recon_synth import REFERENCE, write_jpeg

DJI_XMP = ('<x:xmpmeta><rdf:Description drone-dji:GimbalYawDegree="-92.30" drone-dji:GimbalPitchDegree="+0.10" '
           'drone-dji:FlightYawDegree="-90.8"><drone-dji:RelativeAltitude>+21.5</drone-dji:RelativeAltitude>'
           '</rdf:Description></x:xmpmeta>')


def test_every_format_is_read_and_broken_files_are_listed(tmp_path):
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 255, (60, 80), dtype=np.uint8)
    write_jpeg(tmp_path / "a.jpg", np.stack([gray] * 3, axis=-1))
    cv2.imwrite(str(tmp_path / "b.png"), gray)
    cv2.imwrite(str(tmp_path / "c.tif"), (gray.astype(np.uint16) * 40 + 3000))  # 16-bit grey
    cv2.imwrite(str(tmp_path / "d.tiff"), np.stack([gray.astype(np.uint16) * 200] * 3, axis=-1))  # 16-bit colour
    (tmp_path / "e.jpg").write_bytes((tmp_path / "a.jpg").read_bytes()[:300])
    (tmp_path / "f.png").write_bytes(b"not a png")
    (tmp_path / "notes.txt").write_text("ignored")
    collection = collect_images([tmp_path])
    assert [i.name for i in collection.images] == ["a.jpg", "b.png", "c.tif", "d.tiff"]
    assert [i.bit_depth for i in collection.images] == [8, 8, 16, 16]
    assert [name for name, _ in collection.skipped] == ["e.jpg", "f.png"]
    pixels, _ = decode(tmp_path / "c.tif")
    stretched = to_gray8(pixels)
    assert stretched.dtype == np.uint8 and stretched.max() >= 250 and stretched.min() <= 5


def test_exif_focal_gps_and_dji_xmp(tmp_path):
    position = np.array([1.0, 2.0, 3.0])
    lat, lon, alt = enu_to_wgs84(REFERENCE, position)
    path = tmp_path / "DJI_0001.JPG"
    image = Image.fromarray(np.full((40, 60, 3), 128, np.uint8))
    gps = {piexif.GPSIFD.GPSLatitudeRef: b"N", piexif.GPSIFD.GPSLatitude: _dms(lat),
           piexif.GPSIFD.GPSLongitudeRef: b"E", piexif.GPSIFD.GPSLongitude: _dms(lon),
           piexif.GPSIFD.GPSAltitudeRef: 0, piexif.GPSIFD.GPSAltitude: (round(alt * 1000), 1000)}
    exif = piexif.dump({"0th": {piexif.ImageIFD.Make: b"DJI", piexif.ImageIFD.Model: b"M3E"},
                        "Exif": {piexif.ExifIFD.FocalLength: (1229, 100), piexif.ExifIFD.FocalLengthIn35mmFilm: 24,
                                 piexif.ExifIFD.DateTimeOriginal: b"2025:06:01 10:00:00"}, "GPS": gps})
    image.save(path, format="JPEG", exif=exif, xmp=DJI_XMP.encode())
    info = collect_images([tmp_path]).images[0]
    assert info.make_model == "DJI M3E" and info.focal_mm == pytest.approx(12.29) and info.focal_35mm == 24
    assert np.allclose(wgs84_to_enu(REFERENCE, np.array(info.gps)), position, atol=0.01)
    assert info.xmp == {"GimbalYawDegree": -92.3, "GimbalPitchDegree": 0.1, "FlightYawDegree": -90.8,
                        "RelativeAltitude": 21.5}
    assert info.time.hour == 10
    assert parse_dji_xmp(b"<x/>") == {}


def _dms(value: float) -> tuple:
    d = int(value)
    m = int((value - d) * 60)
    return (d, 1), (m, 1), (round((value - d - m / 60) * 3600 * 1e6), 1_000_000)


def test_several_folders_get_folder_names(tmp_path):
    for folder in ("wide", "zoom"):
        write_jpeg(tmp_path / folder / "DJI_0001.JPG", np.full((40, 60), 100, np.uint8))
    names = [i.name for i in collect_images([tmp_path / "wide", tmp_path / "zoom"]).images]
    assert names == ["wide/DJI_0001.JPG", "zoom/DJI_0001.JPG"]


def test_dji_srt_in_both_firmware_forms(tmp_path):
    srt = tmp_path / "DJI_0001.SRT"
    srt.write_text("1\n00:00:00,000 --> 00:00:00,033\n<font size=\"28\">FrameCnt: 1, DiffTime: 33ms\n"
                   "[iso: 100] [latitude: 32.990021] [longitude: 112.530001] [rel_alt: 1.2 abs_alt: 151.234]"
                   "</font>\n\n2\n00:00:00,033 --> 00:00:00,066\n[latitude : 32.990031] [longtitude : 112.530011] "
                   "[altitude: 151.334]\n\n3\n00:00:01,000 --> 00:00:02,000\nGPS(112.530021,32.990041,151.4) "
                   "HOME(112.5,32.9) D 2.0m\n")
    fixes = parse_srt(srt)
    assert [(f.lat, f.lon, f.alt_m) for f in fixes] == [(32.990021, 112.530001, 151.234),
                                                         (32.990031, 112.530011, 151.334),
                                                         (32.990041, 112.530021, 151.4)]
    assert fixes[2].start_s == 1.0 and fixes[1].end_s == pytest.approx(0.066)
    mid = interpolate_fixes(np.array([0.0495]), np.array([0.0165, 0.0495, 1.5]),
                            np.array([[f.lat, f.lon, f.alt_m] for f in fixes]))
    assert mid[0, 2] == pytest.approx(151.334)
    (tmp_path / "empty.SRT").write_text("1\n00:00:00,000 --> 00:00:01,000\nno fix\n")
    with pytest.raises(UserError, match="no GPS fixes"):
        parse_srt(tmp_path / "empty.SRT")


def test_flight_log_rows_and_a_bad_row(tmp_path):
    log = tmp_path / "flight_log.csv"
    log.write_text("image,time_utc,lat,lon,alt_m,yaw_deg,gimbal_pitch_deg\n"
                   "0001_1.jpg,2025-06-01T09:00:01.000Z,32.99,112.53,150.9,180.0,0.0\n")
    rows = read_flight_log(log)
    assert rows[0].image == "0001_1.jpg" and rows[0].alt_m == 150.9 and rows[0].time.microsecond == 0
    log.write_text(log.read_text() + "0001_2.jpg,yesterday,32.99,112.53,150.9,180.0,0.0\n")
    with pytest.raises(UserError, match=r"flight_log.csv:3: bad flight-log row"):
        read_flight_log(log)
    (tmp_path / "short.csv").write_text("image,lat\n")
    with pytest.raises(UserError, match="lacks column"):
        read_flight_log(tmp_path / "short.csv")


def test_odm_gcp_list_in_utm_and_wgs84(tmp_path):
    gcp = tmp_path / "gcp_list.txt"
    gcp.write_text("WGS84 UTM 49N\n"
                   "237000.0 3654000.0 150.0 100.5 200.25 img001.jpg gcp1\n"
                   "237000.0 3654000.0 150.0 80 40 img002.jpg gcp1\n")
    observations = read_gcp_list(gcp)
    assert len(observations) == 2 and observations[0].name == "gcp1" and observations[1].pixel == (80.0, 40.0)
    assert 32.9 < observations[0].lat < 33.1 and 108 < observations[0].lon < 108.5  # west of zone 49's 111 E
    gcp.write_text("EPSG:4326\n112.53 32.99 150.0 10 20 a.jpg\n")
    assert read_gcp_list(gcp)[0].lat == pytest.approx(32.99)
    gcp.write_text("NOT A CRS\n1 2 3 4 5 a.jpg\n")
    with pytest.raises(UserError, match="unknown coordinate system"):
        read_gcp_list(gcp)


def test_rays_triangulate_to_their_common_point():
    point = np.array([0.3, -0.2, 1.5])
    centres = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.2]], dtype=float)
    assert np.allclose(triangulate(centres, point - centres), point)


def test_video_is_sampled_at_the_chosen_rate(tmp_path):
    path = tmp_path / "flight.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    for k in range(30):
        writer.write(np.full((48, 64, 3), 8 * k, np.uint8))
    writer.release()
    assert video_fps(path) == pytest.approx(30.0)
    frames = list(sample_video(path, rate_hz=12.0))
    assert [f.index for f in frames] == [0, 3, 5, 8, 10, 13, 15, 18, 20, 23, 25, 28]
    assert frames[1].time_s == pytest.approx(0.1) and frames[1].name == "frame_000003.jpg"
    with pytest.raises(UserError, match="not a readable video"):
        list(sample_video(tmp_path / "missing.mp4"))
