"""`qrkit view`: datasets, episodes, eval reports and training runs as one Rerun recording."""

from qrkit.view.recording import DEFAULT_SAVE, Outputs, Summary, choose_outputs, view
from qrkit.view.sources import ViewError

__all__ = ["DEFAULT_SAVE", "Outputs", "Summary", "ViewError", "choose_outputs", "view"]
