"""Writes the "second media type" variant of an OpenAPI document as JSON.

Both pinned generators read only one media type per request body and per response:

* @hey-api/openapi-ts 0.95.0 takes the JSON request body and drops the multipart one
  (hey-api/hey-api#2311, "Support for multiple media types in requestBody", open);
* openapi-python-client 0.29.1 takes the first readable media type of a response and drops
  the others (openapi-generators/openapi-python-client#453, #1004, #1248; PR #1293 open).

So each client is generated twice: from the committed document as it is, and from this copy,
in which every operation that offers a second media type keeps only that one: multipart
request bodies (localize, postQueries) and GeoJSON / PNG answers (localize, postQueries,
getSessionDensity). Nothing else changes: same paths, operation ids and schemas.

Usage: python variant.py IN.yaml OUT.json   (needs ruamel.yaml, which openapi-python-client brings)
"""

import json
import sys

from ruamel.yaml import YAML


def second_media_type(content):
    """`content` without application/json when it offers another media type as well."""
    if content and "application/json" in content and len(content) > 1:
        del content["application/json"]
        return True
    return False


def main():
    src, out = sys.argv[1], sys.argv[2]
    doc = YAML(typ="safe").load(open(src, encoding="utf-8"))
    changed = []
    for path, item in doc["paths"].items():
        for method, op in item.items():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            name = op.get("operationId", f"{method} {path}")
            if second_media_type(op.get("requestBody", {}).get("content")):
                changed.append(f"{name} (request body)")
            for status, response in op["responses"].items():
                if second_media_type(response.get("content")):
                    changed.append(f"{name} ({status} answer)")
    doc["info"]["title"] += " (second media types)"
    with open(out, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=1)
    print("variant: " + ", ".join(changed))


if __name__ == "__main__":
    main()
