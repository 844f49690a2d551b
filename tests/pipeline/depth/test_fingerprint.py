"""The resume check's share of some views (a rank's), as the depth stage takes it from ``reconstruct``."""

from aarmvs.pipeline.depth.fingerprint import NOT_FINISHED, OVERWRITE, ResumeCheck


def test_a_share_of_the_check_keeps_those_views_reasons_and_records() -> None:
    check = ResumeCheck({1: NOT_FINISHED, 3: OVERWRITE}, {1: {"a": 1}, 2: {"a": 2}, 3: {"a": 3}})
    share = check.only([2, 3])
    assert share.stale == {3: OVERWRITE}
    assert share.records == {2: {"a": 2}, 3: {"a": 3}}
    assert share.recomputed() == {OVERWRITE: 1} and check.only([1]).recomputed() == {}
