"""The sun sensor: the cell model (eqs. 2-5), the cell layout and its coverage, ADC frame screening and the sun-vector estimators (ml, eq8, eq10)."""
