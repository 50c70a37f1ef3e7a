"""The plugin author's own test: the framework's checks on the installed strategy."""
from scl_framework.testing import check_strategy


def test_lwf_example_passes_the_framework_checks():
    report = check_strategy("lwf-example")
    assert report["options"] == {"lwf-example": {"lam": 1.0}}


def test_lwf_example_with_an_option_and_combined():
    check_strategy("lwf-example", lam=10.0)
    check_strategy("lwf-example+coreset")
