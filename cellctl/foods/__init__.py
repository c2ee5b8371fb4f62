"""The food profiles shipped with cellctl: one TOML file per food (`cellctl.config.food`);
`dev/` holds the development profiles used for tuning. Data only: a package so that
setuptools ships the files with the package they belong to."""
