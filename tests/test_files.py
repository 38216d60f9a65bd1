"""The one reader of input files (tapeid/files.py): every way a file can be unreadable is refused
with the caller's error, naming the file and what it should have been."""

import pytest

from tapeid.errors import DatasetError, ParameterError
from tapeid.files import read_json_object, read_toml


@pytest.mark.parametrize("read, syntax, invalid", [
    (read_toml, "a = [1,", "not a valid TOML"),
    (read_json_object, '{"a": ', "not a JSON"),
])
def test_every_unreadable_file_is_named_with_what_it_should_be(tmp_path, read, syntax, invalid):
    with pytest.raises(ParameterError, match=r"missing\.x: design file not found"):
        read(tmp_path / "missing.x", "design file", ParameterError)
    with pytest.raises(DatasetError, match=r": is a folder, expected a design file"):
        read(tmp_path, "design file", DatasetError)
    (tmp_path / "bytes.x").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ParameterError, match=rf"bytes\.x: {invalid} design file \(.*utf-8"):
        read(tmp_path / "bytes.x", "design file", ParameterError)
    (tmp_path / "broken.x").write_text(syntax)
    with pytest.raises(ParameterError, match=rf"--plant .*broken\.x: {invalid} design file \("):
        read(tmp_path / "broken.x", "design file", ParameterError, label=f"--plant {tmp_path / 'broken.x'}")


def test_a_json_file_that_is_not_an_object_is_refused(tmp_path):
    (tmp_path / "fit.json").write_text("[1, 2]")
    with pytest.raises(ParameterError, match=r"fit\.json: expected a JSON object \(fit\), got a list"):
        read_json_object(tmp_path / "fit.json", "fit", ParameterError)
    (tmp_path / "ok.json").write_text('{"K": 600.0}')
    assert read_json_object(tmp_path / "ok.json", "fit", ParameterError) == {"K": 600.0}
    (tmp_path / "ok.toml").write_text('format = "tapeid-tune/1"\n[grid]\npoints = 200\n')
    assert read_toml(tmp_path / "ok.toml", "tuning spec", ParameterError) == {"format": "tapeid-tune/1",
                                                                             "grid": {"points": 200}}
