"""The readouts line, the particle panel's markup and the message bar."""

import html
import re
import time

from app.widgets import MessageBar, particles_html, readouts_html
from sim import SimParams


def cell(markup, cls):
    m = re.search(rf'class="{cls}"[^>]*>([^<]*)<', markup)
    return m.group(1) if m else None


def test_readouts_show_the_run_and_its_analysis():
    p = SimParams(st=float("inf"), n=12, hydro="sd", r_lub=8.0, hydro_every=2, dt=0.3)
    out = readouts_html(1234.56, "5,600", p.st, p.n, p,
                        {"V_bar": 0.28712, "V_c": float("nan"), "alpha": -1.374,
                         "alpha_err": 0.031}, "running")
    want = {"gv-time": "1234.6", "gv-rate": "5,600", "gv-st": "∞", "gv-n": "12",
            "gv-hydro": "sd", "gv-hydro-u": "r_lub 8, every 2, dt 0.3", "gv-vbar": "0.287",
            "gv-vc": "–", "gv-alpha": "-1.37 ± 0.03", "gv-status": "running"}
    assert {k: cell(out, k) for k in want} == want
    # the cells may wrap between, never inside
    assert out.count("white-space:nowrap") == 9


def test_readouts_show_the_event_cap_count_always():
    p = SimParams()
    zero = readouts_html(1.0, "1", p.st, p.n, p, None, "running")
    assert cell(zero, "gv-cap") == "0" and cell(zero, "gv-cap-u") == "steps"
    assert "color:#c62828" not in zero.split('class="gv-cap"')[1].split(">")[0]
    three = readouts_html(1.0, "1", p.st, p.n, p, None, "running", cap_hits=3)
    assert cell(three, "gv-cap") == "3"
    assert "color:#c62828" in three.split('class="gv-cap"')[1].split(">")[0]  # red


def test_particles_html_embeds_the_png():
    out = particles_html(b"\x89PNG", t=3.25)
    assert 'alt="particles"' in out and "at t = 3.2" in out
    assert 'src="data:image/png;base64,iVBORw=="' in out
    assert 'alt="no image yet"' in particles_html(b"")
    # a long pipe's picture is wider: the markup takes the image's size
    assert 'width="229" height="576"' in particles_html(b"", 1.0, (229, 576))


def test_message_bar_shows_the_worst_kind_first_and_expires_messages():
    bar = MessageBar()
    assert bar.text == "" and not bar.pane.visible
    bar.show("saved <x>", "success", timeout=0.05)
    bar.show("could not open", "danger", key="open")
    assert bar.pane.alert_type == "danger"
    assert bar.text == "could not open<br>saved &lt;x&gt;"
    time.sleep(0.1)
    bar.render()
    assert html.unescape(bar.text) == "could not open"
    bar.clear("open")
    assert bar.text == "" and not bar.pane.visible
