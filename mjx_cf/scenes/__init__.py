"""Layout data (from LIBERO BDDL), object categories and the LIBERO-CF task registry."""
