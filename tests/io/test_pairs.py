"""pair.txt: round trips, the real DTU list, and errors naming file and line."""


import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.pairs import read_pairs, write_pairs
from tests.support import SHARED



def test_round_trip_keeps_order_and_scores(tmp_path):
    pairs = {3: [(1, 2346.41), (0, 0.1 + 0.2)], 0: [(3, 5.0)], 1: []}
    write_pairs(tmp_path / "pair.txt", pairs)
    back = read_pairs(tmp_path / "pair.txt")
    assert back == pairs and list(back) == [3, 0, 1]


def test_real_dtu_pair_list():
    path = SHARED / "data" / "dtu_pairs" / "configs" / "dtu_pairs.txt"
    if not path.exists():
        pytest.skip("shared DTU pair list not available")
    pairs = read_pairs(path)
    assert sorted(pairs) == list(range(49))
    assert all(len(sources) == 10 for sources in pairs.values())
    assert pairs[0][:3] == [(10, 2346.41), (1, 2036.53), (9, 1243.89)]


def test_blank_lines_are_ignored(tmp_path):
    (tmp_path / "pair.txt").write_text("\n2\n\n0\n1 1 3.5\n1\n\n1 0 3.5\n\n")
    assert read_pairs(tmp_path / "pair.txt") == {0: [(1, 3.5)], 1: [(0, 3.5)]}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty pair file"),
        ("two\n", "line 1: expected the number of views"),
        ("2\n0\n1 1 3.5\n", "line 1 says 2 views, which needs 4 more lines, found 2"),
        ("1\n0\n2 1 3.5\n", "line 3: says 2 source views, which needs 5 numbers, found 3"),
        ("1\n0 1\n1 1 3.5\n", "line 2: expected a reference view id alone"),
        ("1\n0\n1 x 3.5\n", "line 3: bad source entry"),
        ("1\n0\n1 0 3.5\n", "line 3: view 0 lists itself as a source"),
        ("1\n0\n2 1 3.5 1 2\n", "line 3: source view 1 is listed twice"),
        ("2\n0\n1 1 3\n0\n1 1 3\n", "line 4: view 0 is listed twice (first on line 2)"),
    ],
)
def test_malformed_pairs_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "pair.txt"
    path.write_text(text)
    with pytest.raises(AarmvsError) as caught:
        read_pairs(path)
    assert str(path) in str(caught.value) and message in str(caught.value)
