"""One palette: a grasp, a candidate view and the executed grasp have the same colour in the .rrd
(Rerun), the .mcap (Foxglove) and the web app (acevis.viewer.colormaps)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from record_fixtures import make_episode

from acevis.record import layout as L
from acevis.record import palette
from acevis.record.mcap_sink import McapSink
from acevis.record.rerun_sink import RerunSink
from acevis.record.rrd_reader import read_rrd
from acevis.viewer import colormaps as cm


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    episode = make_episode(n_steps=2, n_grasps=20, width=160, height=120)
    out = tmp_path_factory.mktemp("palette")
    for sink in (RerunSink(out / "episode.rrd"), McapSink(out / "episode.mcap")):
        start, steps, end = episode
        sink.start(start)
        for r in steps:
            sink.step(r)
        sink.end(end)
        sink.close()
    return episode, out


def _unpack_rgb(packed: list[int]) -> np.ndarray:
    """Rerun's colours are 0xRRGGBBAA uint32."""
    p = np.asarray(packed, np.uint64)
    return np.stack([(p >> 24) & 255, (p >> 16) & 255, (p >> 8) & 255], -1).astype(np.uint8)


def _mcap_scene(path: Path, topic: str) -> list:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m for _, _, _, m in reader.iter_decoded_messages(topics=[topic])]


def _line_rgb(entity) -> np.ndarray:
    cols = entity.lines[0].colors
    return np.round(np.array([[c.r, c.g, c.b] for c in cols]) * 255.0).astype(np.uint8)


def test_grasp_and_view_colours_agree_in_rerun_foxglove_and_the_web_app(written):
    (_, steps, end), out = written
    first = steps[0]
    q = first.grasps.qualities
    web_grasps = cm.quality_colors(q)  # what the web app paints the grippers with
    scores = np.array([c.score for c in first.candidates])
    reach = np.array([c.reachable for c in first.candidates])
    web_views = cm.score_colors(scores, reach)
    assert (~reach).any() and np.all(web_views[~reach] == cm.UNREACHABLE_RGB)

    rrd = read_rrd(out / "episode.rrd")
    strips = _unpack_rgb(rrd.entities[L.RR_GRASPS].rows["LineStrips3D:colors"][0][1])  # step 0, 4 strips per grasp
    np.testing.assert_array_equal(strips, np.repeat(web_grasps, 4, axis=0))
    for i in range(len(scores)):
        pinhole = rrd.entities[L.rr_candidate(i)].rows["Pinhole:color"][0][1]
        np.testing.assert_array_equal(_unpack_rgb([pinhole])[0], web_views[i])
    executed = rrd.entities[L.RR_EXECUTED].latest("LineStrips3D:colors")
    np.testing.assert_array_equal(_unpack_rgb([executed])[0], cm.outcome_color(end.outcome.value))

    grasps_msg = _mcap_scene(out / "episode.mcap", L.TOPIC_GRASPS)[0]
    np.testing.assert_array_equal(_line_rgb(grasps_msg.entities[0]), np.repeat(web_grasps, 8, axis=0))  # 8 points each
    views_msg = _mcap_scene(out / "episode.mcap", L.TOPIC_CANDIDATES)[0]
    np.testing.assert_array_equal(_line_rgb(views_msg.entities[0]), np.repeat(web_views, 16, axis=0))
    executed_msg = _mcap_scene(out / "episode.mcap", L.TOPIC_EXECUTED)[0]
    np.testing.assert_array_equal(_line_rgb(executed_msg.entities[0])[0], palette.OUTCOME_RGB["success"])


def test_quality_ramp_and_score_range():
    g = palette.quality_colors(np.array([0.0, 0.5, 1.0, np.nan])).astype(int)
    assert g[0, 0] > 200 > g[0, 1] and g[1, 0] > 200 and g[1, 1] > 200 and g[2, 1] > 200 > g[2, 0]  # red, yellow, green
    np.testing.assert_array_equal(g[3], g[0])  # NaN counts as 0
    qm = palette.quality_map_rgba(np.array([[np.nan, 1.0]]))
    assert qm[0, 0, 3] == 0 and qm[0, 1, 3] == 255 and np.array_equal(qm[0, 1, :3], g[2])
    s = palette.score_colors(np.array([1.0, 2.0, 50.0]), np.array([True, True, False]))
    np.testing.assert_array_equal(s, [palette.VIRIDIS[0], palette.VIRIDIS[255], palette.UNREACHABLE_RGB])


def test_stored_viridis_is_matplotlibs():
    import matplotlib

    table = (matplotlib.colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255.0 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(palette.VIRIDIS, table)
