"""Choose the cheapest Mitsuba variant that represents a scene faithfully,
from the scene file itself (the variant must be set before loading)."""

import xml.etree.ElementTree as ET

#: BSDFs whose effect depends on polarisation.
POLARIZING_BSDFS = {"polarizer", "retarder", "circular", "measured_polarized", "pplastic"}
#: Spectrum plugins that RGB cannot express.
SPECTRAL_TYPES = {"blackbody", "regular", "irregular"}


def _spectral_reason(el):
    if el.tag != "spectrum":
        return None
    if el.get("type") in SPECTRAL_TYPES:
        return f"a {el.get('type')} spectrum ('{el.get('name', '?')}')"
    if el.get("filename"):
        return f"a measured spectrum file ({el.get('filename')})"
    if ":" in (el.get("value") or ""):
        return f"wavelength-sampled spectral data ('{el.get('name', '?')}')"
    return None


def choose_variant(path, backend="llvm"):
    """Return (variant, reason) for the scene at ``path``."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"malformed scene file {path}: {e}") from None
    except OSError as e:
        raise ValueError(f"cannot read {path}: {e}") from None
    spectral = polarized = None
    for el in root.iter():
        if el.tag == "bsdf" and el.get("type") in POLARIZING_BSDFS and not polarized:
            polarized = f"a polarising BSDF ({el.get('type')})"
        spectral = spectral or _spectral_reason(el)
    if polarized:
        return f"{backend}_ad_spectral_polarized", f"{polarized} needs polarised light transport"
    if spectral:
        return f"{backend}_ad_spectral", f"{spectral} cannot be expressed in RGB"
    return f"{backend}_ad_rgb", "no spectral or polarising content: RGB is exact and cheapest"
