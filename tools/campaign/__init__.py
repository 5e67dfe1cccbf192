"""The acceptance campaign (`ddev-hil campaign`): the book's chapter 8 experiments and the
standard tests, run in lockstep, one item per module in this package (docs/campaign.md)."""
