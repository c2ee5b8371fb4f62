"""Development food profiles (tuning and checks, never reported as results). Data only."""
