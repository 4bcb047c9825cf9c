"""How good an estimate is: uncertainty (covariance, effective resistance), and quality."""
