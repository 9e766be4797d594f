"""Integer and Boolean connections between foreign FMUs (tests/fixtures/counter, a C FMU
with such ports): mappings in both algorithms, and the connections that are refused."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_byo import (
    _PAIR,
    _counters_ssp,
)

from cosim.base.errors import CosimError
from cosim.engine.master import Master
from cosim.ssp.elements import SspImportError
from cosim.system.description import Component, SystemDescription


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_integer_and_boolean_connections_with_mappings(counter, tmp_path, algorithm):
    """a counts 0, 1, 2, ...; b adds a's count (2 mapped to 100) at the steps where a's
    count is even (odd mapped to not odd): values exchanged at the start of each step from
    the outputs after the previous one, in both algorithms; Integer, Boolean and Real
    outputs recorded."""
    ssp = _counters_ssp(counter, tmp_path / "c.ssp", _PAIR, algorithm)
    assert {"a.count", "a.odd", "a.x", "b.count"} <= set(ssp.record)
    with Master(ssp.system, record=ssp.record) as m:
        rec = m.run(ssp.duration)
    n = len(rec)
    assert n == 12
    k = np.arange(n)
    np.testing.assert_array_equal(rec["a.count"], k)
    np.testing.assert_array_equal(rec["a.odd"], k % 2)
    np.testing.assert_array_equal(rec["a.x"], k)
    expected = np.concatenate(
        [[0], np.cumsum([(100 if j == 2 else j) if j % 2 == 0 else 0 for j in range(n - 1)])]
    )
    np.testing.assert_array_equal(rec["b.count"], expected)


@pytest.mark.parametrize(
    "connection, message",
    [
        (
            '<ssd:Connection startElement="a" startConnector="count" endElement="b" '
            'endConnector="enable"/>',
            r"types Integer and Boolean differ",
        ),
        (
            '<ssd:Connection startElement="a" startConnector="x" endElement="b" '
            'endConnector="inc"/>',
            r"types Real and Integer differ",
        ),
    ],
)
def test_wrong_discrete_connections_are_refused(counter, tmp_path, connection, message):
    ssp = _counters_ssp(counter, tmp_path / "c.ssp", connection)
    with pytest.raises(CosimError, match=message):
        Master(ssp.system, record=ssp.record)


def test_linear_transformation_on_an_integer_connection_is_refused(counter, tmp_path):
    con = (
        '<ssd:Connection startElement="a" startConnector="count" endElement="b" '
        'endConnector="inc"><ssc:LinearTransformation factor="2"/></ssd:Connection>'
    )
    with pytest.raises(
        SspImportError,
        match=r"Connection a.count -> b.inc: "
        r"<LinearTransformation> on an Integer connection",
    ):
        _counters_ssp(counter, tmp_path / "c.ssp", con)
    from cosim.system.description import Connection

    sysd = SystemDescription(
        [Component("a", counter), Component("b", counter)],
        [Connection("a", "count", "b", "inc", factor=2.0)],
    )
    with pytest.raises(
        CosimError,
        match=r"a linear transformation applies to Real "
        r"connections, this one is Integer",
    ):
        Master(sysd)
