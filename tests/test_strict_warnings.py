"""The strict conftest: warnings attributed to gg's modules are errors, other modules' stay warnings."""

import warnings

import pytest


@pytest.mark.parametrize("module", ["gg", "gg.sim.objects", "gg.cli"])
def test_a_warning_of_gg_code_is_an_error(module):
    for category in (UserWarning, DeprecationWarning, RuntimeWarning):
        with pytest.raises(category, match="ours"):
            warnings.warn_explicit("ours", category, filename=module.replace(".", "/") + ".py", lineno=1,
                                   module=module)


@pytest.mark.parametrize("module", ["numpy.lib", "jax._src.api", "ggplot", "tests.test_x"])
def test_a_warning_of_other_code_stays_a_warning(module):
    seen = []
    with warnings.catch_warnings():  # the test's filters (the conftest's included), output captured here
        warnings.showwarning = lambda message, *args, **kwargs: seen.append(str(message))
        warnings.warn_explicit("theirs", DeprecationWarning, filename="x.py", lineno=1, module=module)
    assert seen == ["theirs"]
