"""Contact laws: small pure functions of pair geometry, material parameters and history."""
from jaxdem.contacts.geometry import ContactGeometry, ContactResult, PairHistory
from jaxdem.contacts.hill import HillParams, hill_contact, hill_params
from jaxdem.contacts.linear import LinearParams, linear_contact, linear_params

DRY, RUPTURED, WET = 0, 1, 2

__all__ = ["ContactGeometry", "ContactResult", "PairHistory", "HillParams", "hill_contact",
           "LinearParams", "linear_contact", "DRY", "RUPTURED", "WET", "hill_params",
           "linear_params"]
