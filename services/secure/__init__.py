"""The secure profile: credentials per role, the router's access control list, optional mTLS."""
