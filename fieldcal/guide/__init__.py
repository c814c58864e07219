"""The guided session (``fieldcal guide``): the operator is walked through a campaign's
procedures one step at a time, through the same engine and store as ``fieldcal run``."""
