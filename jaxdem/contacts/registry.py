"""Registry of contact laws: the name an interaction gives -> its law record (contacts/law.py).
Adding a law: write its module (params pytree, check, reads, evaluate, a `LAW` record) and
add one line here."""
from __future__ import annotations

from jaxdem import validation as V
from jaxdem.contacts import bonds, dashpot, hill, linear

PAIR_LAWS = {
    "hill": hill.LAW,
    "linear": linear.LAW,
    "spring-dashpot": dashpot.LAW,
}

BOND_LAWS = {
    "pbond": bonds.PBOND,
    "beam": bonds.BEAM,
}

# what an interaction that names no law uses
DEFAULT_PAIR_LAW, DEFAULT_BOND_LAW = "hill", "pbond"

# ball-wall contacts: the linear law on a facet (walls carry emod, krat, fric)
wall_contact = linear.facet_contact


def pair_law(name: str, where="interaction law"):
    V.check_choice(where, name, tuple(PAIR_LAWS))
    return PAIR_LAWS[name]


def bond_law(name: str, where="bond interaction law"):
    V.check_choice(where, name, tuple(BOND_LAWS))
    return BOND_LAWS[name]


def law_of(params):
    """The pair or bond law whose parameter class `params` is."""
    for law in (*PAIR_LAWS.values(), *BOND_LAWS.values()):
        if isinstance(params, law.params):
            return law
    raise V.ConfigError(f"no registered contact law takes {type(params).__name__}")
