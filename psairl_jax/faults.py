"""File-system faults named as people name them: the errno behind an exception (a full disk, no
permission, a read-only file system), for the one-line failure message of every command.

Its own module, importing nothing of the package, so that `checkpoint` (which names a failed save)
and `errors` (which prints the line) can both use it without importing each other.
"""

from __future__ import annotations

import errno
import re

# errno -> the cause as people name it
CAUSES = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EROFS: "the file system is read-only",
    errno.EFBIG: "a file reached the file-size limit",
}
REMEDIES = {
    errno.ENOSPC: "once space is freed",
    errno.EDQUOT: "once space is freed",
    errno.EACCES: "once the permissions are fixed",
    errno.EPERM: "once the permissions are fixed",
    errno.EROFS: "once the file system is writable",
    errno.EFBIG: "once the limit is raised",
}


def fault_errno(e: BaseException) -> int | None:
    """The errno of a file-system fault behind `e` (ENOSPC, EDQUOT, EACCES, EPERM, EROFS), or None.

    Follows the exception's causes and contexts: orbax wraps the OSError of a failed write, and
    tensorstore reports one as ValueError("RESOURCE_EXHAUSTED: ... No space left on device
    [os_error_code='28']").
    """
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in CAUSES:
            return e.errno
        text = str(e)
        code = re.search(r"os_error_code='(\d+)'", text)
        if code and int(code.group(1)) in CAUSES:
            return int(code.group(1))
        if "RESOURCE_EXHAUSTED" in text or "No space left on device" in text:
            return errno.ENOSPC
        if "Read-only file system" in text:
            return errno.EROFS
        if "Permission denied" in text or "PERMISSION_DENIED" in text:
            return errno.EACCES
        e = e.__cause__ or e.__context__
    return None
