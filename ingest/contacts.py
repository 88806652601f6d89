"""Contacts of a capture: moved to :mod:`grasplib.record_contacts` (the authoring tool applies the same rules
before it writes a capture, and grasplib never imports ingest); these names stay importable from here."""
from grasplib.record_contacts import (  # noqa: F401 - re-exported
    MIN_CONTACTS,
    Contacts,
    auto_contacts,
    check_reach,
    choose_triangle,
    manual_contacts,
    site_surface,
)
