"""The design job of ``dobsym design MODEL.toml``: the model file, the design (DOBC + ESO,
+ DOBP), its report and its C package, written atomically into an output folder.
"""



# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._io import (
    MARKER,
    OutputExistsError,
    OutputFolderError,
    OutputTarget,
    commit,
    prepare_output,
    staging,
    write_marker,
)
from ._job import DesignResult, run_design
from ._report import report_markdown, report_plots
from ._schema import (
    CHAINS,
    LAWS,
    MAX_DELAY_INPUTS,
    MAX_DIM,
    MAX_FILE_BYTES,
    MAX_ORDER,
    MAX_R,
    REFERENCE_KINDS,
    DesignSpec,
    ModelFileError,
    load_design_file,
    parse_design,
)

__all__ = [
    "CHAINS",
    "DesignResult",
    "DesignSpec",
    "LAWS",
    "MARKER",
    "MAX_DELAY_INPUTS",
    "MAX_DIM",
    "MAX_FILE_BYTES",
    "MAX_ORDER",
    "MAX_R",
    "ModelFileError",
    "OutputExistsError",
    "OutputFolderError",
    "OutputTarget",
    "REFERENCE_KINDS",
    "commit",
    "load_design_file",
    "parse_design",
    "prepare_output",
    "report_markdown",
    "report_plots",
    "run_design",
    "staging",
    "write_marker",
]
