"""The paper study: comparison, reports and figures."""
