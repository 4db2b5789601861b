"""The one error type of the build: an input it cannot use, with a message that says why."""


class PipelineError(ValueError):
    """A scene folder, an option or an earlier result that the pipeline cannot use.

    The message names the file or the option and, where there is one, the way out (an option to
    pass, a file to move away). The CLI prints it as one line and exits with code 2.
    """
