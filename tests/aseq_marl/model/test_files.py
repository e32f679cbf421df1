"""aseq_marl.model.files: bounded reads of user files (no special files, no oversized ones, no
repeated keys) and atomic writes that leave nothing half-written on a full disk."""

import errno
import os
import socket

import pytest

from aseq_marl.model import files as F


def test_a_regular_file_within_the_limit_is_read_whole(tmp_path):
    f = tmp_path / "c.json"
    f.write_bytes(b'{"a": 1}')
    assert F.read_bounded(f, 8) == b'{"a": 1}'
    assert F.read_json(f) == {"a": 1}


@pytest.mark.parametrize("special,kind", [("/dev/zero", "a character device"), ("/dev/null", "a character device")])
def test_a_device_is_refused_before_it_is_read(special, kind):
    if not os.path.exists(special):
        pytest.skip(f"no {special} here")
    with pytest.raises(F.FileReadError, match=f"config file '{special}' is {kind}, not a regular file"):
        F.read_json(special)


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)  # opening it for reading would block until a writer came: it is never opened
    with pytest.raises(F.FileReadError, match=r"pipe\.json' is a FIFO \(named pipe\), not a regular file"):
        F.read_json(fifo)


def test_a_socket_and_a_folder_are_refused(tmp_path):
    with pytest.raises(F.FileReadError, match="is a folder, not a regular file"):
        F.read_bounded(tmp_path, 10, "config file")
    path = tmp_path / "s.sock"
    if len(str(path)) > 100:
        pytest.skip("socket path too long for AF_UNIX")
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(path))
        with pytest.raises(F.FileReadError, match="is a socket, not a regular file"):
            F.read_bounded(path, 10, "config file")


def test_a_file_over_the_limit_is_refused_naming_it_and_the_limit(tmp_path):
    f = tmp_path / "big.json"
    f.write_bytes(b" " * 2048)
    with pytest.raises(F.FileReadError, match=r"config file '.*big\.json' is 2048 bytes, more than the 1024 bytes"):
        F.read_bounded(f, 1024, "config file")
    assert len(F.read_bounded(f, 2048, "config file")) == 2048


def test_the_limits_are_documented_sizes():
    assert F.MAX_CONFIG_BYTES == 4 * F.MIB
    assert F.MAX_SCENARIO_FILE_BYTES >= 34_000_000  # a 100,000-scenario file
    assert F.MAX_MODEL_BYTES >= F.MAX_CONFIG_BYTES


def test_the_caller_error_class_is_raised():
    class MyError(ValueError):
        pass
    with pytest.raises(MyError, match="scenario file '/dev/zero'"):
        F.read_bounded("/dev/zero", 10, "scenario file", MyError)


def test_a_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        F.read_bounded(tmp_path / "nope.json", 10)


# -- repeated keys --------------------------------------------------------------------------------

def test_a_repeated_json_key_is_an_error_naming_it_at_any_depth():
    with pytest.raises(F.DuplicateKeyError, match="duplicate key 'seed'"):
        F.loads_json('{"seed": 1, "seed": 2}')
    with pytest.raises(F.DuplicateKeyError, match="duplicate key 'episodes'"):
        F.loads_json('{"qlearning": {"episodes": 5, "episodes": 6}}')
    assert F.loads_json('{"a": {"x": 1}, "b": {"x": 2}}') == {"a": {"x": 1}, "b": {"x": 2}}  # same key, two objects


def test_read_json_names_the_file_and_the_key(tmp_path):
    f = tmp_path / "cfg.json"
    f.write_text('{"seed": 1, "seed": 2}')
    with pytest.raises(F.FileReadError, match=r"config file '.*cfg\.json': duplicate key 'seed'"):
        F.read_json(f)


@pytest.mark.parametrize("text,key", [
    ("a = 1\na = 2\n", "a"),
    ('[[scenario]]\nname = "x"\nname = "y"\n', "name"),
    ("[t]\nb = 1\n[t]\nc = 2\n", "t"),
    ("x.y = 1\nx.y = 2", "x.y"),
    ("a = {b = 1, b = 2}\n", "b"),
])
def test_a_repeated_toml_key_is_an_error_naming_it(text, key):
    """tomllib refuses these already, but says 'Cannot overwrite a value (at line 2, column 6)':
    the error names the key."""
    with pytest.raises(F.DuplicateKeyError, match=f"duplicate key '{key}'"):
        F.loads_toml(text)


def test_other_toml_errors_stay_tomllib_errors():
    import tomllib
    with pytest.raises(tomllib.TOMLDecodeError):
        F.loads_toml("a = [\n")


# -- writes on a full disk ------------------------------------------------------------------------

def _full_disk(monkeypatch):
    real = os.fdopen

    def fdopen(fd, *args, **kwargs):
        f = real(fd, *args, **kwargs)

        class Full:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, data):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            def __getattr__(self, name):
                return getattr(f, name)
        return Full()
    monkeypatch.setattr(F.os, "fdopen", fdopen)


def test_a_full_disk_leaves_the_old_file_and_no_temporary_and_names_the_target(tmp_path, monkeypatch):
    target = tmp_path / "config.json"
    target.write_text("old")
    _full_disk(monkeypatch)
    with pytest.raises(OSError) as e:
        F.atomic_write_text(target, "new")
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(target)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_atomic_write_via_removes_its_temporary_when_the_writer_fails(tmp_path):
    target = tmp_path / "curve.png"

    def writer(tmp):
        tmp.write_bytes(b"half")
        raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT))
    with pytest.raises(OSError) as e:
        F.atomic_write_via(target, writer)
    assert e.value.errno == errno.EDQUOT and e.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []
    F.atomic_write_via(target, lambda tmp: tmp.write_bytes(b"whole"))
    assert target.read_bytes() == b"whole" and sorted(p.name for p in tmp_path.iterdir()) == ["curve.png"]


def test_save_figure_writes_the_suffix_format_atomically(tmp_path):
    seen = {}

    class Fig:
        def savefig(self, path, **kw):
            seen.update(kw)
            path.write_bytes(b"\x89PNG")
    F.save_figure(Fig(), tmp_path / "f.png", dpi=50)
    assert seen == {"format": "png", "dpi": 50} and (tmp_path / "f.png").read_bytes() == b"\x89PNG"
