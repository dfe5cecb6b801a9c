"""File formats: mixture JSON/CSV, sample CSV, configs, BOP datasets and results."""
