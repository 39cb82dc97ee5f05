from services import results


def test_results_with_no_router_up_is_a_clear_error(endpoint, capsys):
    assert results.main(["--connect", endpoint, "--timeout", "0.5"]) == 1
    error = capsys.readouterr().err
    assert f"nothing to ask at {endpoint}" in error and "router up?" in error
