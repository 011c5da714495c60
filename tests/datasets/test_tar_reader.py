"""The shard reader's own tar parsing (``tar_writer._members``) against :mod:`tarfile`."""

import io
import tarfile

import pytest

from gadet.datasets.shards.tar_writer import _members, _Progress, iter_tar_samples, write_tar

LONG_DIR = "d" * 120  # a path over ustar's 100-character name field


def _tar_bytes(members, fmt, extra=()):
    """A tar of ``members`` (name -> bytes) in format ``fmt``; ``extra``: TarInfo added first."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=fmt) as tar:
        for info in extra:
            tar.addfile(info)
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def _by_tarfile(raw):
    with tarfile.open(fileobj=io.BytesIO(raw)) as tar:
        return [(m.name, tar.extractfile(m).read()) for m in tar if m.isfile()]


def _by_reader(raw, path="x.tar"):
    return list(_members(io.BytesIO(raw), path, _Progress()))


MEMBERS = {
    "a.points.npy": bytes(range(256)) * 5,  # 1280 bytes: not a multiple of the block
    "a.meta.json": b"{}",
    "b.points.npy": b"",  # an empty payload
    f"{LONG_DIR}/c.meta.json": b'{"k": 1}',
}


@pytest.mark.parametrize("fmt", [tarfile.GNU_FORMAT, tarfile.USTAR_FORMAT, tarfile.PAX_FORMAT])
def test_members_equal_tarfile_in_every_format(fmt):
    if fmt == tarfile.USTAR_FORMAT:  # ustar splits the long path into its prefix field
        members = {k.replace(LONG_DIR, "d" * 90 + "/" + "e" * 20): v for k, v in MEMBERS.items()}
    else:  # GNU: a long-name header; pax: an extended header, read by tarfile
        members = MEMBERS
    raw = _tar_bytes(members, fmt)
    got = _by_reader(raw)
    assert got == _by_tarfile(raw)
    assert [n for n, _ in got] == list(members)


def test_directories_and_links_hand_over_to_tarfile():
    folder = tarfile.TarInfo("dir")
    folder.type = tarfile.DIRTYPE
    link = tarfile.TarInfo("dir/link")
    link.type, link.linkname = tarfile.SYMTYPE, "a.meta.json"
    raw = _tar_bytes({"a.meta.json": b"{}", "b.meta.json": b"[]"}, tarfile.GNU_FORMAT,
                     extra=[folder, link])
    assert _by_reader(raw) == [("a.meta.json", b"{}"), ("b.meta.json", b"[]")]


def _shard(tmp_path):
    samples = [{"__key__": k, "points.npy": bytes(700), "meta.json": b'{"id": "%s"}' % k.encode()}
               for k in ("s0", "s1")]
    path = tmp_path / "train-000000.tar"
    write_tar(path, samples)
    with tarfile.open(path) as tar:
        infos = tar.getmembers()
    return path, infos


def test_samples_are_grouped_by_key(tmp_path):
    path, _ = _shard(tmp_path)
    samples = list(iter_tar_samples(path))
    assert [s["__key__"] for s in samples] == ["s0", "s1"]
    assert samples[1] == {"__key__": "s1", "__url__": str(path), "meta.json": b'{"id": "s1"}',
                          "points.npy": bytes(700)}


def test_a_cut_payload_names_the_shard_and_the_last_whole_member(tmp_path):
    path, infos = _shard(tmp_path)
    third = infos[2]  # s1.meta.json, then s1.points.npy (700 bytes)
    fourth = infos[3]
    path.write_bytes(path.read_bytes()[: fourth.offset_data + 100])
    with pytest.raises(ValueError) as err:
        list(iter_tar_samples(path))
    text = str(err.value)
    assert str(path) in text and repr(third.name) in text and "(100 of 700 bytes)" in text


def test_a_bad_checksum_and_a_missing_end_marker_are_refused(tmp_path):
    path, infos = _shard(tmp_path)
    raw = path.read_bytes()
    flipped = bytearray(raw)
    flipped[infos[1].offset + 10] ^= 0x01  # the second header's name
    path.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=f"after member '{infos[0].name}' .bad header checksum "
                                         f"at byte {infos[1].offset}."):
        list(iter_tar_samples(path))
    end = infos[-1].offset_data + 1024  # s1.points.npy: 700 bytes padded to 1024
    path.write_bytes(raw[:end])  # every member whole, no zero blocks after them
    with pytest.raises(ValueError, match=f"after member '{infos[-1].name}' .no end-of-archive"):
        list(iter_tar_samples(path))
    path.write_bytes(raw[: end + 512])  # one zero block of the two
    with pytest.raises(ValueError, match="no end-of-archive marker"):
        list(iter_tar_samples(path))
