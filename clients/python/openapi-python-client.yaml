# Configuration of openapi-python-client 0.29.1 (scripts/clients.sh). Two workarounds, both for
# generator bugs; the document is right in both cases.
#
# 1. 0.29.1 reads only JSON, text/*, application/octet-stream and *+json answers; for any other
#    media type it warns "Unsupported content_type image/png" and leaves the answer out of the
#    client (openapi-generators/openapi-python-client#607, open). Reading image/png as
#    octet-stream gives the PNG's bytes (`File.payload`) for renderBev, getTile and, in the
#    variant client, getSessionDensity.
content_type_overrides:
  image/png: application/octet-stream
# 2. An operation with a required request body in two media types (localize, postQueries: JSON
#    or multipart) gets `body: … | Unset = UNSET` without an import of `Unset`, so its module
#    fails to import with "NameError: name 'Unset' is not defined"
#    (openapi-generators/openapi-python-client#1451, open; fix in PR #1478). The first hook adds
#    the import; the other two are the generator's default hooks for --meta none (they sort
#    imports and drop the ones a module does not use).
post_hooks:
  - "sed -i 's/^from \\.\\.\\.types import Response, UNSET$/from ...types import Response, UNSET, Unset/' api/*/*.py"
  - "ruff check . --fix-only --extend-select=I"
  - "ruff format ."
