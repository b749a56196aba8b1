"""relacc_analyzer: Navigation errors against a reference, recorded into MCAP; Allan deviations, impact ratios (eq. 20), RMSE tables and figures."""
