"""The server's own parts: the status page, releasing a closed tab's memory."""

import json
import sys
import threading
import urllib.request

import pytest

from app.server import release_memory, rss_mb, serve, thread_times

linux = pytest.mark.skipif(not sys.platform.startswith("linux"),
                           reason="/proc and glibc's malloc_trim are Linux's")


@linux
def test_release_memory_returns_a_threads_freed_heap():
    """Memory freed by a thread stays in its malloc arena (resident) until
    malloc_trim hands the free pages back; 200 MB of 4 kB blocks with every
    16th kept alive is the fragmented heap a closed tab leaves."""
    keep = []

    def work():
        blocks = [bytearray(4000) for _ in range(50_000)]
        keep.extend(blocks[::16])
        del blocks

    t = threading.Thread(target=work)
    t.start()
    t.join()
    before = rss_mb()
    assert release_memory() is True
    after = rss_mb()
    # measured: 299 -> 131 MB; 15/16 of 200 MB were free
    assert before - after > 100.0
    assert len(keep) == 3125


@linux
def test_thread_times_and_rss_of_this_process():
    times = thread_times()
    assert threading.current_thread().name in times
    run_s, wait_s = times[threading.current_thread().name]
    assert run_s > 0 and wait_s >= 0
    assert 10.0 < rss_mb() < 1e5
    assert rss_mb(pid=2 ** 31) is None  # no such process


def test_status_page_of_a_served_dashboard(tmp_path):
    from app.browser import free_port

    port = free_port()
    server, slots = serve(port=port, threaded=True, max_sims=3, run_dir=tmp_path,
                          verbose=False)
    try:
        for _ in range(100):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/granviz/status",
                                            timeout=2) as r:
                    st = json.loads(r.read().decode())
                break
            except OSError:
                threading.Event().wait(0.1)
        else:
            raise AssertionError("the server did not answer")
        assert (st["max_sims"], st["running"], st["runs"]) == (3, 0, [])
        assert sys.platform != "linux" or st["rss_mb"] > 10.0
        assert isinstance(st["thread_times_s"], dict)
    finally:
        server.stop()
        server.join(10)
    assert not server.is_alive()
    with pytest.raises(ValueError, match="is not a directory"):
        serve(port=port, threaded=True, run_dir=tmp_path / "missing", verbose=False)
